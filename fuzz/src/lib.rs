//! The fuzz targets' mutator. Half of the mutations are libFuzzer's own on the raw bytes; the
//! other half know the file's structure and keep it, so that the input gets past the parser to
//! the code behind it:
//! - JSON files (routines, scenes, problems, frames, trajectories, settings, model configs,
//!   manifests, the editor's state, a glTF's JSON): the value tree is changed at a random node —
//!   a number set to an extreme (0, −1, 1e308, 1e-310, 2⁵³, 2⁶⁴ − 1, …), a string to an empty,
//!   long, path-like or maneuver name, an array element removed or repeated (up to a thousand
//!   times), a key removed or added, a node's type changed — and written back as JSON;
//! - safetensors files (model weights, dataset chunks, checkpoints): their JSON header is
//!   changed the same way (dtype, shape, data offsets, the metadata, and the JSON held in the
//!   metadata's strings) with the 8-byte length fixed up, or values in the data set to NaN,
//!   infinity or huge;
//! - GLB meshes: the JSON chunk changed as above and the chunk lengths fixed up, or the binary
//!   chunk's bytes changed;
//! - OBJ meshes: a line repeated, removed, or a number or index on it set to an extreme;
//! - distance-field caches: a header field (dims, resolution, origin) set to an extreme, the key
//!   kept.

use serde_json::{Map, Value};

/// A small deterministic generator (xorshift64*), seeded by libFuzzer.
struct Rng(u64);

impl Rng {
    fn new(seed: u32) -> Rng {
        Rng((seed as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 { 0 } else { (self.next() % n as u64) as usize }
    }
    fn chance(&mut self, one_in: usize) -> bool {
        self.below(one_in) == 0
    }
}

/// libFuzzer's custom mutator: mutates `data[..size]` in place, returns the new size (at most
/// `max_size`).
pub fn mutate(data: &mut [u8], size: usize, max_size: usize, seed: u32) -> usize {
    let mut rng = Rng::new(seed);
    if rng.chance(2) {
        return libfuzzer_sys::fuzzer_mutate(data, size, max_size);
    }
    let input = &data[..size];
    let out = if input.starts_with(b"glTF") {
        glb(input, &mut rng)
    } else if input.starts_with(SDF_MAGIC) {
        Some(sdf(input, &mut rng))
    } else if let Some(v) = json(input) {
        let mut v = v;
        for _ in 0..1 + rng.below(3) {
            mutate_value(&mut v, &mut rng);
        }
        Some(serde_json::to_vec(&v).unwrap_or_default())
    } else if let Some(o) = safetensors(input, &mut rng) {
        Some(o)
    } else if input.iter().all(|b| b.is_ascii()) && input.contains(&b'\n') {
        Some(obj(input, &mut rng))
    } else {
        None
    };
    match out {
        Some(o) if o.len() <= max_size && !o.is_empty() => {
            data[..o.len()].copy_from_slice(&o);
            o.len()
        }
        _ => libfuzzer_sys::fuzzer_mutate(data, size, max_size),
    }
}

const SDF_MAGIC: &[u8] = b"AERODMS1";

fn json(b: &[u8]) -> Option<Value> {
    let first = b.iter().find(|c| !c.is_ascii_whitespace())?;
    if *first != b'{' && *first != b'[' {
        return None;
    }
    serde_json::from_slice(b).ok()
}

/// Every node's path (as indices into objects' and arrays' entries), depth first.
fn paths(v: &Value, at: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
    out.push(at.clone());
    let children: Vec<&Value> = match v {
        Value::Array(a) => a.iter().collect(),
        Value::Object(o) => o.values().collect(),
        _ => return,
    };
    for (i, c) in children.into_iter().enumerate() {
        at.push(i);
        paths(c, at, out);
        at.pop();
    }
}

fn node<'a>(v: &'a mut Value, path: &[usize]) -> &'a mut Value {
    let mut cur = v;
    for &i in path {
        cur = match cur {
            Value::Array(a) => &mut a[i],
            Value::Object(o) => o.values_mut().nth(i).expect("path from paths()"),
            _ => unreachable!("paths() only descends into arrays and objects"),
        };
    }
    cur
}

const NUMBERS: &[f64] = &[
    0.0,
    -0.0,
    -1.0,
    1.0,
    0.5,
    2.0,
    1e308,
    -1e308,
    1e-310,
    1e-300,
    9007199254740993.0,
    1.8446744073709552e19,
    -9.223372036854776e18,
    4294967296.0,
    1e9,
    1e6,
    3600.0,
    3601.0,
    4097.0,
    1001.0,
    65536.0,
];

const STRINGS: &[&str] = &[
    "",
    "any",
    "power_loop",
    "barrel_roll",
    "split_s",
    "immelmann",
    "wall_ride",
    "room",
    "../scenes/room.json",
    "/dev/zero",
    "/",
    ".",
    "block.obj",
    "mesh.obj",
    "F32",
    "F64",
    "U8",
    "I64",
    "BF16",
    "aerodm.routine",
    "aerodm.scene",
    "aerodm.trajectory",
    "aerodm.frames",
    "aerodm.model",
    "box",
    "cylinder",
    "mesh",
    "sphere",
    "hull",
    "surface",
    "auto",
    "NaN",
    "Infinity",
    "\u{0}",
    "é∑\u{202e}",
];

fn mutate_value(root: &mut Value, rng: &mut Rng) {
    let mut all = Vec::new();
    paths(root, &mut Vec::new(), &mut all);
    let path = all[rng.below(all.len())].clone();
    // A string holding JSON (safetensors metadata, a checkpoint's description): change inside.
    if let Value::String(s) = node(root, &path)
        && let Ok(mut inner) = serde_json::from_str::<Value>(s)
        && (inner.is_object() || inner.is_array())
        && rng.chance(2)
    {
        mutate_value(&mut inner, rng);
        *s = inner.to_string();
        return;
    }
    let n = node(root, &path);
    match rng.below(8) {
        // A change of the same type.
        0..=4 => match n {
            Value::Number(x) => {
                let f = x.as_f64().unwrap_or(0.0);
                let v = match rng.below(4) {
                    0 => f * 2.0,
                    1 => -f,
                    2 => f + 1.0,
                    _ => NUMBERS[rng.below(NUMBERS.len())],
                };
                *n = if v.fract() == 0.0 && v.abs() < 1.8e19 && rng.chance(2) {
                    if v >= 0.0 { Value::from(v as u64) } else { Value::from(v as i64) }
                } else {
                    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
                };
            }
            Value::String(s) => {
                *s = match rng.below(3) {
                    0 => s.repeat(1 + rng.below(64)),
                    _ => STRINGS[rng.below(STRINGS.len())].to_string(),
                };
            }
            Value::Array(a) if !a.is_empty() => {
                let i = rng.below(a.len());
                match rng.below(4) {
                    0 => {
                        a.remove(i);
                    }
                    1 => {
                        let k = [1, 2, 10, 100, 1000][rng.below(5)];
                        let e = a[i].clone();
                        for _ in 0..k {
                            a.insert(i, e.clone());
                        }
                    }
                    2 => a.reverse(),
                    _ => a.truncate(i),
                }
            }
            Value::Object(o) if !o.is_empty() => {
                let keys: Vec<String> = o.keys().cloned().collect();
                let k = &keys[rng.below(keys.len())];
                if rng.chance(2) {
                    o.remove(k);
                } else {
                    let v = o[k].clone();
                    o.insert(format!("{k}_"), v);
                }
            }
            Value::Bool(b) => *b = !*b,
            _ => *n = Value::from(NUMBERS[rng.below(NUMBERS.len())]),
        },
        // Another type.
        5 => {
            *n = match rng.below(6) {
                0 => Value::Null,
                1 => Value::Bool(true),
                2 => Value::Array(vec![]),
                3 => Value::Object(Map::new()),
                4 => Value::from(STRINGS[rng.below(STRINGS.len())]),
                _ => Value::Array(vec![n.clone(), n.clone()]),
            };
        }
        // A copy of another node here.
        6 => {
            let other = all[rng.below(all.len())].clone();
            let v = node(root, &other).clone();
            *node(root, &path) = v;
        }
        // Wrap in an array or object.
        _ => {
            let v = n.clone();
            *n = if rng.chance(2) { Value::Array(vec![v]) } else { Value::Object(Map::from_iter([("x".into(), v)])) };
        }
    }
}

fn safetensors(b: &[u8], rng: &mut Rng) -> Option<Vec<u8>> {
    let n = u64::from_le_bytes(b.get(..8)?.try_into().ok()?) as usize;
    let header = b.get(8..8usize.checked_add(n)?)?;
    let mut v: Value = serde_json::from_slice(header).ok()?;
    let data = &b[8 + n..];
    if rng.chance(3) && data.len() >= 4 {
        // A value in the data: NaN, infinity, huge.
        let mut d = data.to_vec();
        let i = rng.below(d.len() / 4) * 4;
        let x: f32 = [f32::NAN, f32::INFINITY, f32::MAX, -1e30, 0.0][rng.below(5)];
        d[i..i + 4].copy_from_slice(&x.to_le_bytes());
        let mut out = b[..8 + n].to_vec();
        out.extend_from_slice(&d);
        return Some(out);
    }
    mutate_value(&mut v, rng);
    let h = serde_json::to_vec(&v).ok()?;
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    Some(out)
}

fn glb(b: &[u8], rng: &mut Rng) -> Option<Vec<u8>> {
    let u = |o: usize| b.get(o..o + 4).map(|s| u32::from_le_bytes(s.try_into().unwrap_or([0; 4])) as usize);
    let json_len = u(12)?;
    let j = b.get(20..20usize.checked_add(json_len)?)?;
    let rest = &b[20 + json_len..];
    let mut bin = rest.get(8..).map(|s| s.to_vec()).unwrap_or_default();
    let mut v: Value = serde_json::from_slice(j).ok()?;
    if rng.chance(3) && !bin.is_empty() {
        for _ in 0..1 + rng.below(8) {
            let i = rng.below(bin.len());
            bin[i] = [0u8, 0xff, 0x7f, 0x80][rng.below(4)];
        }
    } else {
        mutate_value(&mut v, rng);
    }
    let mut js = serde_json::to_vec(&v).ok()?;
    while js.len() % 4 != 0 {
        js.push(b' ');
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + js.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(js.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&js);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    Some(out)
}

fn obj(b: &[u8], rng: &mut Rng) -> Vec<u8> {
    let text = String::from_utf8_lossy(b);
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    if lines.is_empty() {
        return b.to_vec();
    }
    let i = rng.below(lines.len());
    match rng.below(4) {
        0 => {
            let l = lines[i].clone();
            for _ in 0..[1, 10, 100][rng.below(3)] {
                lines.insert(i, l.clone());
            }
        }
        1 => {
            lines.remove(i);
        }
        _ => {
            let mut words: Vec<String> = lines[i].split_whitespace().map(String::from).collect();
            if words.len() > 1 {
                let w = 1 + rng.below(words.len() - 1);
                words[w] =
                    ["0", "-1", "1e308", "nan", "inf", "99999999", "-99999999", "1/2/3", "0/0", "4294967296", ""]
                        [rng.below(11)]
                    .to_string();
                lines[i] = words.join(" ");
            }
        }
    }
    let mut out = lines.join("\n").into_bytes();
    out.push(b'\n');
    out
}

fn sdf(b: &[u8], rng: &mut Rng) -> Vec<u8> {
    // Magic (8), key (32), dims (3 × u64), resolution, origin (4 × f64), values (f32).
    let mut out = b.to_vec();
    if out.len() < 96 {
        return out;
    }
    let field = rng.below(7);
    let o = 40 + field * 8;
    let bytes = if field < 3 {
        [0u64, 1, 2, 1 << 20, u64::MAX, 1 << 32, 3][rng.below(7)].to_le_bytes()
    } else {
        [0.0f64, -1.0, f64::NAN, f64::INFINITY, 1e-300, 1e300, -1e300][rng.below(7)].to_le_bytes()
    };
    out[o..o + 8].copy_from_slice(&bytes);
    out
}
