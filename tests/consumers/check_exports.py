#!/usr/bin/env python3
"""Consumer-side checks of aerodm's exports, sharing no code with aerodm.

Usage: check_exports.py TRAJ.json STATE.csv CRAZYFLIE.csv SHOW.skyc

Each export is parsed the way its consumer parses it (formats.md) and compared with the aerodm
trajectory, evaluated here from its JSON polynomials:
  * full-state CSV: the standard csv module, columns read by name;
  * Crazyflie CSV: the semantics of uav_trajectories' uav_trajectory.py (skip line 1, at least
    33 numbers per row: duration, then 8 ascending coefficients per axis x, y, z, yaw in local
    piece time);
  * Skybrush .skyc: a ZIP with show.json and the $ref'd trajectory JSON, the structure of
    Skybrush's test fixtures; Bezier segments evaluated by de Casteljau.
Exits non-zero with a message on the first failure.
"""
import csv
import json
import math
import sys
import zipfile

TOL = 1e-3  # metres


def fail(msg):
    print(f"FAIL: {msg}")
    sys.exit(1)


def load_trajectory(path):
    doc = json.load(open(path))
    if doc.get("format") != "aerodm.trajectory":
        fail(f"{path}: not an aerodm trajectory")
    return [(p["duration"], p["coeffs"]) for p in doc["trajectory"]["pieces"]]


def poly(c, t):
    acc = 0.0
    for x in reversed(c):
        acc = acc * t + x
    return acc


def traj_pos(pieces, t):
    for k, (dur, coeffs) in enumerate(pieces):
        if t <= dur or k == len(pieces) - 1:
            t = min(max(t, 0.0), dur)
            return [poly([c[a] for c in coeffs], t) for a in range(3)]
        t -= dur


def duration(pieces):
    return sum(d for d, _ in pieces)


def check_state_csv(pieces, path):
    # As common readers do: the first line is the header (csv.DictReader, pandas.read_csv).
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        fail(f"{path}: no rows")
    meta_path = path[: -len(".csv")] + ".meta.json" if path.endswith(".csv") else path + ".meta.json"
    try:
        meta = json.load(open(meta_path))
    except OSError as e:
        fail(f"{path}: no sidecar {meta_path}: {e}")
    dt = float(meta["dt"])
    if meta.get("rows") != len(rows):
        fail(f"{path}: the sidecar says {meta.get('rows')} rows, the file has {len(rows)}")
    need = "t,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,w_x,w_y,w_z,a_lin_x,a_lin_y,a_lin_z,a_rot_x,a_rot_y,a_rot_z,u_1,u_2,u_3,u_4,jerk_x,jerk_y,jerk_z,snap_x,snap_y,snap_z".split(",")
    missing = [c for c in need if c not in rows[0]]
    if missing:
        fail(f"{path}: missing columns {missing}")
    worst = 0.0
    for r in rows:
        t = float(r["t"])
        p = traj_pos(pieces, t)
        worst = max(worst, math.dist(p, [float(r["p_x"]), float(r["p_y"]), float(r["p_z"])]))
        qn = math.sqrt(sum(float(r[k]) ** 2 for k in ("q_w", "q_x", "q_y", "q_z")))
        if abs(qn - 1.0) > 1e-6:
            fail(f"{path}: quaternion norm {qn} at t={t}")
        # Collective thrust is the sum of the rotor thrusts.
        u = sum(float(r[f"u_{i}"]) for i in range(1, 5))
        if abs(u - float(r["thrust"])) > 1e-6 * max(1.0, abs(u)):
            fail(f"{path}: rotor thrusts sum to {u}, not {r['thrust']}")
    ts = [float(r["t"]) for r in rows]
    # A fixed step from 0, every row on the grid.
    for k, t in enumerate(ts):
        if abs(t - k * dt) > 1e-9:
            fail(f"{path}: row {k} at t = {t}, not on the {dt} s grid")
    total = duration(pieces)
    speed = lambda r: math.sqrt(sum(float(r[f"v_{a}"]) ** 2 for a in "xyz"))
    if meta["ends"] == "hover":
        # The last row is the first grid time at or after the end, at rest there.
        if not (ts[-1] >= total - 1e-9 and ts[-1] < total + dt):
            fail(f"{path}: ends at {ts[-1]}, the trajectory at {total} (step {dt})")
        end = rows[-1]
        if speed(end) > 1e-6 or any(abs(float(end[f"w_{a}"])) > 1e-6 for a in "xyz"):
            fail(f"{path}: says it ends in a hover, but its last row moves")
        if abs(float(end["thrust"]) - sum(float(end[f"u_{i}"]) for i in range(1, 5))) > 1e-6:
            fail(f"{path}: the last row's rotor thrusts do not sum to its thrust")
    else:
        if not (ts[-1] <= total + 1e-9 and ts[-1] > total - dt):
            fail(f"{path}: ends at {ts[-1]}, the trajectory at {total} (step {dt})")
    if speed(rows[0]) > 1e-6:
        fail(f"{path}: starts moving ({speed(rows[0])} m/s)")
    if worst > TOL:
        fail(f"{path}: position error {worst} m")
    return f"full-state CSV: {len(rows)} rows, max position error {worst:.2e} m"


def check_crazyflie(pieces, path):
    # uav_trajectory.loadcsv: skiprows=1, usecols=range(33)
    with open(path) as f:
        lines = f.read().splitlines()[1:]
    polys = []
    for line in lines:
        vals = [float(x) for x in line.split(",") if x.strip() != ""]
        if len(vals) < 33:
            fail(f"{path}: a row has {len(vals)} numbers, needs 33")
        polys.append((vals[0], vals[1:9], vals[9:17], vals[17:25], vals[25:33]))
    if len(polys) < 2:
        fail(f"{path}: Crazyswarm2 needs at least two pieces")
    total = sum(p[0] for p in polys)
    if abs(total - duration(pieces)) > 1e-9:
        fail(f"{path}: total duration {total} vs {duration(pieces)}")

    def evaluate(t):
        # uav_trajectory.Trajectory4D.eval: find the piece, evaluate in local time.
        for k, (dur, px, py, pz, pyaw) in enumerate(polys):
            if t <= dur or k == len(polys) - 1:
                return [poly(px, t), poly(py, t), poly(pz, t)]
            t -= dur

    worst = 0.0
    n = 4000
    for i in range(n + 1):
        t = total * i / n
        worst = max(worst, math.dist(evaluate(t), traj_pos(pieces, t)))
    if worst > TOL:
        fail(f"{path}: position error {worst} m")
    return f"Crazyflie CSV: {len(polys)} pieces, max position error {worst:.2e} m"


def check_skyc(pieces, path):
    z = zipfile.ZipFile(path)
    for info in z.infolist():
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            fail(f"{path}: {info.filename} uses compression {info.compress_type}")
    show = json.loads(z.read("show.json"))
    if show.get("version") != 1:
        fail(f"{path}: show.json version {show.get('version')}")
    val = show["settings"]["validation"]
    for k in ("maxAltitude", "maxVelocityXY", "maxVelocityZ", "maxVelocityZUp"):
        if not isinstance(val.get(k), (int, float)):
            fail(f"{path}: settings.validation.{k} missing")
    drones = show["swarm"]["drones"]
    if len(drones) != 1 or drones[0]["type"] != "generic":
        fail(f"{path}: expected one generic drone")
    settings = drones[0]["settings"]
    if len(settings["home"]) != 3:
        fail(f"{path}: home must be [x, y, z]")
    ref = settings["trajectory"]["$ref"]
    name = ref.split("#")[0]
    name = name[2:] if name.startswith("./") else name
    if not name.endswith(".json"):
        fail(f"{path}: referenced file {name} must end in .json")
    traj = json.loads(z.read(name))
    if traj.get("version") != 1:
        fail(f"{path}: trajectory version {traj.get('version')}")
    pts = traj["points"]
    if any(len(p) != 3 for p in pts):
        fail(f"{path}: every point must have exactly 3 elements")
    if pts[0][2]:
        fail(f"{path}: the first point has no control points")
    if any(len(p[2]) > 2 for p in pts):
        fail(f"{path}: a segment has more than 2 control points (degree > 3)")
    ts = [p[0] for p in pts]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        fail(f"{path}: point times must increase")
    takeoff = traj.get("takeoffTime", 0.0)

    def casteljau(ctrl, u):
        while len(ctrl) > 1:
            ctrl = [[a + (b - a) * u for a, b in zip(p, q)] for p, q in zip(ctrl, ctrl[1:])]
        return ctrl[0]

    def evaluate(t):
        t -= takeoff
        if t <= ts[0]:
            return pts[0][1]
        for prev, cur in zip(pts, pts[1:]):
            if t <= cur[0]:
                u = (t - prev[0]) / (cur[0] - prev[0])
                return casteljau([prev[1]] + cur[2] + [cur[1]], u)
        return pts[-1][1]

    worst = 0.0
    total = duration(pieces)
    n = 4000
    for i in range(n + 1):
        t = total * i / n
        worst = max(worst, math.dist(evaluate(t + takeoff), traj_pos(pieces, t)))
    if worst > TOL:
        fail(f"{path}: position error {worst} m")
    return f"Skybrush .skyc: {len(pts) - 1} segments, max position error {worst:.2e} m"


def main():
    if len(sys.argv) != 5:
        fail(__doc__)
    pieces = load_trajectory(sys.argv[1])
    for msg in (check_state_csv(pieces, sys.argv[2]), check_crazyflie(pieces, sys.argv[3]), check_skyc(pieces, sys.argv[4])):
        print(msg)
    print("consumers: 3 passed, 0 failed")


if __name__ == "__main__":
    main()
