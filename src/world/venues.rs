//! Seeded, reproducible generators of the four venues (`aerodm scene generate`), and their
//! render meshes.
//!
//! * `forest`: a 40 × 40 × 10 m random forest — trunks (vertical cylinders) with canopies
//!   (spheres) from 3 m up, Poisson-disc spaced ≥ 3 m apart (closer than a loop is wide, so an
//!   unguided maneuver meets trees), a clearing at the start.
//! * `factory`: a 40 × 30 × 12 m outdoor plant — pipe runs (capsules) on supports, tanks,
//!   girder frames, stacked crates and a gantry crane.
//! * `workshop`: a 24 × 12 × 4 m indoor workshop with a low ceiling — partition walls with
//!   doorways, machines and shelving.
//! * `room`: the 12 × 6 × 4 m motion-capture arena of the paper's flights — columns and gates.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::mesh::{RenderPart, TriangleMesh};
use super::scene::{Obstacle, SCENE_FORMAT, SCENE_VERSION, Scene, Shape, StartPose};
use super::tessellate::tessellate;
use crate::base::Aabb;

/// The venues the generator knows.
pub const VENUES: [&str; 4] = ["forest", "factory", "workshop", "room"];

struct Builder {
    obstacles: Vec<Obstacle>,
    rng: ChaCha8Rng,
}

impl Builder {
    fn add(&mut self, name: String, shape: Shape) {
        self.obstacles.push(Obstacle { name: Some(name), shape });
    }
    fn bx(&mut self, name: String, center: [f64; 3], half: [f64; 3], yaw: f64) {
        self.add(name, Shape::Box { center, half_extents: half, yaw });
    }
    fn r(&mut self, lo: f64, hi: f64) -> f64 {
        self.rng.random_range(lo..hi)
    }
}

fn scene(
    name: &str,
    seed: u64,
    description: &str,
    bounds: Aabb,
    target: Aabb,
    start: [f64; 3],
    obstacles: Vec<Obstacle>,
) -> Scene {
    Scene {
        format: SCENE_FORMAT.to_string(),
        version: SCENE_VERSION,
        name: name.to_string(),
        description: Some(description.to_string()),
        bounds,
        drone_radius: 0.25,
        safety_margin: 0.15,
        start: StartPose { pos: start, yaw: 0.0 },
        target_region: target,
        obstacles,
        render_mesh: Some(format!("../assets/venues/{name}.glb")),
        generator: Some(format!("aerodm {} scene generate {name} --seed {seed}", env!("CARGO_PKG_VERSION"))),
    }
}

/// Poisson-disc points in a rectangle (dart throwing with a fixed number of tries).
fn poisson(
    rng: &mut ChaCha8Rng,
    lo: [f64; 2],
    hi: [f64; 2],
    spacing: f64,
    keep_out: &[([f64; 2], f64)],
) -> Vec<[f64; 2]> {
    let mut pts: Vec<[f64; 2]> = Vec::new();
    let area = (hi[0] - lo[0]) * (hi[1] - lo[1]);
    let tries = (area / (spacing * spacing) * 30.0) as usize;
    for _ in 0..tries {
        let p = [rng.random_range(lo[0]..hi[0]), rng.random_range(lo[1]..hi[1])];
        let far = |q: &[f64; 2], d: f64| (p[0] - q[0]).hypot(p[1] - q[1]) >= d;
        if pts.iter().all(|q| far(q, spacing)) && keep_out.iter().all(|(c, r)| far(c, *r)) {
            pts.push(p);
        }
    }
    pts
}

fn forest(seed: u64) -> Scene {
    let mut b = Builder { obstacles: Vec::new(), rng: ChaCha8Rng::seed_from_u64(seed) };
    let start = [2.0, 0.0, 1.5];
    let pts = poisson(&mut b.rng, [0.8, -19.2], [39.2, 19.2], 3.0, &[([2.0, 0.0], 2.5)]);
    for (i, p) in pts.iter().enumerate() {
        let trunk_r = b.r(0.15, 0.3);
        let height = b.r(3.0, 6.5);
        let canopy = b.r(0.8, 1.5);
        b.add(format!("tree {i} trunk"), Shape::Cylinder { base: [p[0], p[1], 0.0], radius: trunk_r, height });
        b.add(
            format!("tree {i} canopy"),
            Shape::Sphere { center: [p[0], p[1], height + 0.6 * canopy], radius: canopy },
        );
    }
    let bounds = Aabb { min: [0.0, -20.0, 0.0], max: [40.0, 20.0, 10.0] };
    let target = Aabb { min: [1.0, -19.0, 0.8], max: [39.0, 19.0, 4.0] };
    scene(
        "forest",
        seed,
        "Random forest: trunks and low canopies at >= 3 m spacing, closer than a loop is wide.",
        bounds,
        target,
        start,
        b.obstacles,
    )
}

fn factory(seed: u64) -> Scene {
    let mut b = Builder { obstacles: Vec::new(), rng: ChaCha8Rng::seed_from_u64(seed) };
    // Tanks along the north side.
    let mut x = 6.0;
    let mut k = 0;
    while x < 36.0 {
        let r = b.r(1.2, 2.2);
        let h = b.r(4.0, 8.0);
        let y = b.r(9.0, 12.0);
        b.add(format!("tank {k}"), Shape::Cylinder { base: [x, y, 0.0], radius: r, height: h });
        x += 2.0 * r + b.r(2.5, 4.5);
        k += 1;
    }
    // Pipe runs on supports, at varying heights, crossing the plant.
    for p in 0..4 {
        let y = -10.0 + 5.0 * p as f64 + b.r(-1.0, 1.0);
        let z = b.r(2.5, 6.0);
        let (x0, x1) = (b.r(2.0, 10.0), b.r(28.0, 38.0));
        let r = b.r(0.12, 0.3);
        b.add(format!("pipe {p}"), Shape::Capsule { a: [x0, y, z], b: [x1, y, z], radius: r });
        let mut sx = x0 + 1.0;
        let mut s = 0;
        while sx < x1 {
            b.bx(format!("pipe {p} support {s}"), [sx, y, 0.5 * z], [0.1, 0.1, 0.5 * z], 0.0);
            sx += b.r(6.0, 9.0);
            s += 1;
        }
        // A riser from the run to the ground.
        let rx = b.r(x0 + 2.0, x1 - 2.0);
        b.add(format!("pipe {p} riser"), Shape::Capsule { a: [rx, y, 0.0], b: [rx, y, z], radius: r });
    }
    // Girder frames: columns with a beam on top, some diagonal braces.
    for g in 0..3 {
        let cx = 8.0 + 11.0 * g as f64 + b.r(-1.0, 1.0);
        let cy = b.r(-6.0, 2.0);
        let h = b.r(5.0, 8.0);
        let span = b.r(4.0, 6.0);
        for (c, dy) in [(0, -0.5 * span), (1, 0.5 * span)] {
            b.bx(format!("girder {g} column {c}"), [cx, cy + dy, 0.5 * h], [0.15, 0.15, 0.5 * h], 0.0);
        }
        b.bx(format!("girder {g} beam"), [cx, cy, h], [0.15, 0.5 * span + 0.15, 0.2], 0.0);
        b.add(
            format!("girder {g} brace"),
            Shape::Capsule { a: [cx, cy - 0.5 * span, 0.5], b: [cx, cy + 0.5 * span, h - 0.3], radius: 0.06 },
        );
    }
    // Stacked crates in a few yards.
    for yard in 0..5 {
        let (cx, cy) = (b.r(4.0, 36.0), b.r(-13.0, -8.0));
        let stacks = b.rng.random_range(2..5);
        for s in 0..stacks {
            let (sx, sy) = (cx + 1.3 * s as f64, cy + b.r(-0.3, 0.3));
            let levels = b.rng.random_range(1..4);
            let yaw = b.r(-0.2, 0.2);
            for l in 0..levels {
                b.bx(
                    format!("crate yard {yard} stack {s} level {l}"),
                    [sx, sy, 0.6 + 1.2 * l as f64],
                    [0.6, 0.6, 0.6],
                    yaw,
                );
            }
        }
    }
    // A gantry crane across the middle: two legs and a girder, with a hook block.
    let gx = b.r(16.0, 24.0);
    for (l, y) in [(0, -12.0), (1, 12.0)] {
        b.bx(format!("gantry leg {l}"), [gx, y, 4.5], [0.3, 0.3, 4.5], 0.0);
    }
    b.bx("gantry girder".into(), [gx, 0.0, 9.2], [0.4, 12.3, 0.3], 0.0);
    let hz = b.r(5.0, 7.0);
    b.add("gantry cable".into(), Shape::Capsule { a: [gx, 1.0, hz], b: [gx, 1.0, 8.9], radius: 0.03 });
    b.bx("gantry hook block".into(), [gx, 1.0, hz - 0.3], [0.3, 0.3, 0.3], 0.0);
    let bounds = Aabb { min: [0.0, -15.0, 0.0], max: [40.0, 15.0, 12.0] };
    let target = Aabb { min: [1.0, -14.0, 0.8], max: [39.0, 14.0, 8.0] };
    scene(
        "factory",
        seed,
        "Outdoor factory: small, complex, unstructured obstacles — pipe runs and risers, tanks, girder frames, stacked crates, a gantry crane.",
        bounds,
        target,
        [2.0, 0.0, 1.5],
        b.obstacles,
    )
}

fn workshop(seed: u64) -> Scene {
    let mut b = Builder { obstacles: Vec::new(), rng: ChaCha8Rng::seed_from_u64(seed) };
    let (lx, ly, lz) = (24.0, 12.0, 4.0);
    // Partition walls across the hall, each with one or two doorways (full height gaps).
    let mut x = 5.0;
    let mut w = 0;
    while x < lx - 3.0 {
        let door = b.r(1.6, 2.4);
        let dy = b.r(-ly / 2.0 + 1.5, ly / 2.0 - 1.5 - door);
        let (y0, y1) = (-ly / 2.0, ly / 2.0);
        let top = if b.rng.random_bool(0.5) { lz } else { b.r(2.6, 3.2) };
        if dy - y0 > 0.05 {
            b.bx(
                format!("partition {w} left"),
                [x, 0.5 * (y0 + dy), 0.5 * top],
                [0.1, 0.5 * (dy - y0), 0.5 * top],
                0.0,
            );
        }
        if y1 - (dy + door) > 0.05 {
            b.bx(
                format!("partition {w} right"),
                [x, 0.5 * (dy + door + y1), 0.5 * top],
                [0.1, 0.5 * (y1 - dy - door), 0.5 * top],
                0.0,
            );
        }
        x += b.r(4.0, 5.5);
        w += 1;
    }
    // A mezzanine-like overhead duct along the hall.
    b.add("overhead duct".into(), Shape::Capsule { a: [1.0, 3.5, 3.4], b: [lx - 1.0, 3.5, 3.4], radius: 0.25 });
    // Machines and shelving in each bay.
    for bay in 0..6 {
        let bx = 1.5 + 4.0 * bay as f64 + b.r(0.0, 1.0);
        if bx > lx - 1.5 {
            break;
        }
        let by = b.r(-4.5, 4.5);
        let (hx, hy, hz) = (b.r(0.4, 0.9), b.r(0.4, 1.0), b.r(0.5, 0.9));
        let yaw = b.r(-0.3, 0.3);
        b.bx(format!("machine {bay}"), [bx, by, hz], [hx, hy, hz], yaw);
        let side = if by > 0.0 { -1.0 } else { 1.0 };
        b.bx(format!("shelving {bay}"), [bx + 0.5, side * (ly / 2.0 - 0.4), 1.25], [1.0, 0.3, 1.25], 0.0);
    }
    let bounds = Aabb { min: [0.0, -ly / 2.0, 0.0], max: [lx, ly / 2.0, lz] };
    let target = Aabb { min: [0.6, -ly / 2.0 + 0.6, 0.6], max: [lx - 0.6, ly / 2.0 - 0.6, lz - 0.6] };
    scene(
        "workshop",
        seed,
        "Indoor industrial workshop: a 4 m ceiling, partitions across the hall with doorways, machines, shelving and an overhead duct.",
        bounds,
        target,
        [1.5, 0.0, 1.5],
        b.obstacles,
    )
}

fn room(seed: u64) -> Scene {
    let mut b = Builder { obstacles: Vec::new(), rng: ChaCha8Rng::seed_from_u64(seed) };
    for c in 0..4 {
        let x = 2.5 + 2.4 * c as f64 + b.r(-0.3, 0.3);
        let y = if c % 2 == 0 { b.r(-2.0, -1.0) } else { b.r(1.0, 2.0) };
        b.add(format!("column {c}"), Shape::Cylinder { base: [x, y, 0.0], radius: 0.2, height: 4.0 });
    }
    for g in 0..2 {
        let x = 4.0 + 4.5 * g as f64 + b.r(-0.4, 0.4);
        let y = b.r(-0.8, 0.8);
        let (width, height) = (1.6, b.r(1.6, 2.2));
        for (s, dy) in [(0, -0.5 * width), (1, 0.5 * width)] {
            b.bx(format!("gate {g} post {s}"), [x, y + dy, 0.5 * height], [0.05, 0.05, 0.5 * height], 0.0);
        }
        b.bx(format!("gate {g} bar"), [x, y, height + 0.05], [0.05, 0.5 * width + 0.05, 0.05], 0.0);
    }
    let bounds = Aabb { min: [0.0, -3.0, 0.0], max: [12.0, 3.0, 4.0] };
    let target = Aabb { min: [0.5, -2.5, 0.5], max: [11.5, 2.5, 3.5] };
    scene(
        "room",
        seed,
        "The paper's 12 × 6 × 4 m motion-capture room: enclosed, with columns and gates.",
        bounds,
        target,
        [1.0, 0.0, 1.2],
        b.obstacles,
    )
}

/// Generates a venue by name.
pub fn generate(name: &str, seed: u64) -> Option<Scene> {
    Some(match name {
        "forest" => forest(seed),
        "factory" => factory(seed),
        "workshop" => workshop(seed),
        "room" => room(seed),
        _ => return None,
    })
}

/// Render parts of a scene: the ground and every primitive obstacle, coloured by kind.
pub fn render_parts(scene: &Scene) -> Vec<RenderPart> {
    let color_of = |name: &str| -> (&'static str, [f32; 4]) {
        let n = name.to_ascii_lowercase();
        if n.contains("canopy") {
            ("foliage", [0.18, 0.42, 0.16, 1.0])
        } else if n.contains("trunk") {
            ("bark", [0.36, 0.24, 0.14, 1.0])
        } else if n.contains("crate") || n.contains("shelving") {
            ("wood", [0.62, 0.45, 0.25, 1.0])
        } else if n.contains("tank") {
            ("tank", [0.70, 0.72, 0.74, 1.0])
        } else if n.contains("pipe") || n.contains("duct") {
            ("pipe", [0.80, 0.55, 0.15, 1.0])
        } else if n.contains("gate") {
            ("gate", [0.90, 0.30, 0.20, 1.0])
        } else if n.contains("gantry") || n.contains("girder") {
            ("steel", [0.85, 0.70, 0.10, 1.0])
        } else if n.contains("machine") {
            ("machine", [0.25, 0.40, 0.60, 1.0])
        } else {
            ("structure", [0.60, 0.60, 0.62, 1.0])
        }
    };
    let mut parts: Vec<RenderPart> = Vec::new();
    let (lo, hi) = (scene.bounds.lo(), scene.bounds.hi());
    let ground = TriangleMesh {
        vertices: vec![
            Vector3::new(lo.x, lo.y, lo.z),
            Vector3::new(hi.x, lo.y, lo.z),
            Vector3::new(hi.x, hi.y, lo.z),
            Vector3::new(lo.x, hi.y, lo.z),
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    };
    parts.push(RenderPart { name: "ground".into(), color: [0.42, 0.44, 0.40, 1.0], mesh: ground });
    for (i, o) in scene.obstacles.iter().enumerate() {
        let Some(mesh) = tessellate(&o.shape) else { continue };
        let name = o.name.clone().unwrap_or_else(|| format!("obstacle {i}"));
        let (material, color) = color_of(&name);
        match parts.iter_mut().find(|p| p.name == material) {
            Some(p) => p.mesh.append(&mesh),
            None => parts.push(RenderPart { name: material.into(), color, mesh }),
        }
    }
    parts
}
