#!/usr/bin/env python3
"""Writes the fuzz targets' seed corpus (fuzz/corpus/NAME/) from the project's own files.

Run from the repository root after `cargo build --release`; the trajectory, frames, tiny
model and checkpoint seeds are made by aerodm itself (`optimize`, `plan --frames`, `train`,
`export-model` on tests/data/dataset_sample), the small chunk and distance-field cache by
rewriting real ones in their formats (src/dataset/store.rs, src/world/sdf.rs). libFuzzer then
grows each folder; what it adds is committed with the seeds.
"""
import json, math, os, shutil, struct, subprocess, sys, tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AERODM = os.environ.get("AERODM", os.path.expanduser("~/.cache/aerodm-target/release/aerodm"))
CORPUS = os.path.join(ROOT, "fuzz", "corpus")
TINY = os.path.join(ROOT, "tests", "data", "tiny_model")
SAMPLE = os.path.join(ROOT, "tests", "data", "dataset_sample")
SDF_KEY = b"aerodm fuzz distance-field key!!"


def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "seed-" + name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


def copy(target, path):
    with open(os.path.join(ROOT, path), "rb") as f:
        put(target, os.path.basename(path), f.read())


def run(*args):
    subprocess.run([AERODM, *args], check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def read_st(path):
    b = open(path, "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    return json.loads(b[8:8 + n]), b[8 + n:]


def write_st(header, tensors):
    """tensors: name -> (dtype, shape, bytes), in order."""
    off, h, data = 0, dict(header), b""
    for name, (dt, shape, raw) in tensors.items():
        h[name] = {"dtype": dt, "shape": shape, "data_offsets": [off, off + len(raw)]}
        off += len(raw)
        data += raw
    hb = json.dumps(h, separators=(",", ":")).encode()
    hb += b" " * (-len(hb) % 8)
    return struct.pack("<Q", len(hb)) + hb + data


def small_chunk(records):
    header, data = read_st(os.path.join(SAMPLE, "chunk_00001.safetensors"))
    meta = header.pop("__metadata__")
    out = {}
    for name, t in sorted(header.items(), key=lambda kv: kv[1]["data_offsets"][0]):
        a, b = t["data_offsets"]
        n = t["shape"][0]
        per = (b - a) // n
        out[name] = (t["dtype"], [records] + t["shape"][1:], data[a:a + per * records])
    info = json.loads(meta["aerodm"]) if "aerodm" in meta else None
    if info is not None and "records" in info:
        info["records"] = records
        meta["aerodm"] = json.dumps(info)
    else:
        for k, v in meta.items():
            try:
                j = json.loads(v)
            except ValueError:
                continue
            if isinstance(j, dict) and "records" in j:
                j["records"] = records
                meta[k] = json.dumps(j)
    return write_st({"__metadata__": meta}, out)


def sdf_cache(n):
    # Magic, key, dims (u64 × 3), resolution, origin (f64 × 4), values (f32): a sphere.
    res, origin = 0.5, (-1.0, -1.0, -1.0)
    head = b"AERODMS1" + SDF_KEY + struct.pack("<3Q", n, n, n) + struct.pack("<4d", res, *origin)
    vals = []
    for i in range(n):
        for j in range(n):
            for k in range(n):
                p = [origin[0] + i * res, origin[1] + j * res, origin[2] + k * res]
                vals.append(math.sqrt(sum(c * c for c in p)) - 0.6)
    return head + struct.pack("<%df" % len(vals), *vals)


def main():
    shutil.rmtree(CORPUS, ignore_errors=True)
    tmp = tempfile.mkdtemp()
    # The tiny model and its checkpoint: two training steps of a 2-head, width-8 network.
    cfg = {"model": {"d_model": 8, "layers": 1, "heads": 2, "ff": 16, "actions": 5}, "diffusion_steps": 4,
           "steps": 2, "batch": 4, "warmup": 1, "log_every": 1, "validate_every": 2, "validation_samples": 8,
           "checkpoint_every": 1}
    json.dump(cfg, open(os.path.join(tmp, "cfg.json"), "w"))
    run("train", "--data", SAMPLE, "--config", os.path.join(tmp, "cfg.json"), "--out", os.path.join(tmp, "run"))
    shutil.rmtree(TINY, ignore_errors=True)
    run("export-model", "--run", os.path.join(tmp, "run"), "--data", SAMPLE, "--out", TINY)
    for f in os.listdir(TINY):
        if f not in ("config.json", "aerodm.safetensors"):
            os.remove(os.path.join(TINY, f))
    copy("model_config", "tests/data/tiny_model/config.json")
    copy("model_weights", "tests/data/tiny_model/aerodm.safetensors")
    put("checkpoint", "tiny.safetensors", open(os.path.join(tmp, "run", "checkpoint.safetensors"), "rb").read())
    put("settings", "train.json", json.dumps(cfg))
    # Routines, scenes, problems, maneuvers.
    for d, target in [("tests/data/routines", "routine"), ("assets/routines", "routine"), ("scenes", "scene"),
                      ("assets/problems", "problem"), ("assets/maneuvers", "settings"), ("assets/shows", "show")]:
        for f in sorted(os.listdir(os.path.join(ROOT, d))):
            if f.endswith(".json"):
                copy(target, os.path.join(d, f))
    copy("show", "assets/routines/room5.json")  # a routine file opens as a one-drone show
    copy("settings", "assets/train/small.json")
    for name, text in [("empty.json", "{}"), ("vehicle.json", '{"mass": 1.0, "v_max": 8.0}'),
                       ("sim.json", '{"dt": 0.001, "k_p": 6.0}'), ("post.json", '{"alpha_deg": 30.0}'),
                       ("guidance.json", '{"steps": 10, "step_size": 0.1, "margin": 0.5}')]:
        put("settings", name, text)
    put("scene", "mesh_obstacle.json", json.dumps({
        "format": "aerodm.scene", "version": 1, "name": "block",
        "bounds": {"min": [-5, -5, 0], "max": [5, 5, 4]}, "drone_radius": 0.25, "safety_margin": 0.15,
        "target_region": {"min": [-4, -4, 0.5], "max": [4, 4, 3.5]}, "start": {"pos": [-3, 0, 1]},
        "obstacles": [{"name": "block", "shape": {"type": "mesh", "path": "block.obj", "offset": [0, 0, 0]}}]}))
    # Meshes.
    copy("mesh", "tests/data/block.obj")
    copy("mesh", "assets/venues/room.glb")
    # A trajectory and frames made by aerodm.
    run("optimize", "assets/problems/power_loop.json", "-o", os.path.join(tmp, "t.json"))
    put("trajectory", "power_loop.json", open(os.path.join(tmp, "t.json"), "rb").read())
    run("plan", "tests/data/routines/room3.json", "-o", os.path.join(tmp, "p.json"), "--frames",
        os.path.join(tmp, "f.json"), "--keep-failed")
    put("frames", "room3.json", open(os.path.join(tmp, "f.json"), "rb").read())
    # Dataset files.
    copy("manifest", "tests/data/dataset_sample/manifest.json")
    put("chunk", "3records.safetensors", small_chunk(3))
    put("sdf_cache", "sphere5.sdf", sdf_cache(5))
    # The editor's state.
    put("editor_state", "recent.json", json.dumps(["/tmp/show.json", "routines/room5.json"]))
    copy("editor_state", "tests/data/routines/room3.json")
    shutil.rmtree(tmp)
    for t in sorted(os.listdir(CORPUS)):
        print(t, len(os.listdir(os.path.join(CORPUS, t))))


if __name__ == "__main__":
    sys.exit(main())
