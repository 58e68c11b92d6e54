#!/usr/bin/env python3
"""Consumer-side checks of aerodm's exports, sharing no code with aerodm.

Usage: check_exports.py TRAJ.json STATE.csv CRAZYFLIE.csv SHOW.skyc
       check_exports.py --show SHOW.skyc (TRAJ.json STATE.csv CRAZYFLIE.csv #rrggbb)...

Each export is parsed the way its consumer parses it (formats.md) and compared with the aerodm
trajectory, evaluated here from its JSON polynomials:
  * full-state CSV: the standard csv module, columns read by name, the sidecar <stem>.meta.json;
    every column against the others: yaw = the heading of the quaternion, the attitude's change
    against w, w's against a_rot, yaw's against yaw_rate, the rotor thrusts against thrust, w and
    a_rot through the sidecar's vehicle and within [0, max]; rest at the start and, for a hover,
    at the end; a fixed step;
  * Crazyflie CSV: the semantics of uav_trajectories' uav_trajectory.py (skip line 1, at least
    33 numbers per row: duration, then 8 ascending coefficients per axis x, y, z, yaw in local
    piece time); its attitude (built as uav_trajectory.py builds it from acceleration and yaw)
    and yaw rate against the full-state file where the Crazyflie's yaw convention is regular;
  * Skybrush .skyc: a ZIP with show.json and the $ref'd trajectory JSON, the structure of
    Skybrush's test fixtures; Bezier segments evaluated by de Casteljau; with --show, every
    drone of the archive against its own trajectory over the whole show (held at its end, as
    the player holds the last point) and its light program (base64 ledctrl bytecode, decoded
    here as libskybrush's player reads it) against the drone's colour.
Exits non-zero with a message on the first failure.
"""
import base64
import csv
import json
import bisect
import itertools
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


def derivative(c, t, order):
    for _ in range(order):
        c = [k * x for k, x in enumerate(c)][1:]
    return poly(c, t)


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
    if any(abs(float(rows[0][f"w_{a}"])) > 1e-6 for a in "xyz"):
        fail(f"{path}: starts turning")
    heading = check_heading(path, rows)
    joints = list(itertools.accumulate(d for d, _ in pieces))[:-1]
    consistency = check_rates(path, rows, dt, total if meta["ends"] == "hover" else None, joints)
    rotors = check_rotors(path, rows, meta)
    summary = f"full-state CSV: {len(rows)} rows, max position error {worst:.2e} m; {heading}; {consistency}; {rotors}"
    return summary, rows


def quat(r):
    return [float(r[k]) for k in ("q_w", "q_x", "q_y", "q_z")]


def rotation(q):
    w, x, y, z = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def check_heading(path, rows):
    # `yaw` is the heading of the row's quaternion (Z-Y-X Euler yaw): compared as the ground
    # projection of body x, (R00, R10), which is well defined even near a vertical nose.
    worst = 0.0
    for r in rows:
        R = rotation(quat(r))
        c, s = R[0][0], R[1][0]
        n = math.hypot(c, s)
        yaw = float(r["yaw"])
        err = math.hypot(n * math.cos(yaw) - c, n * math.sin(yaw) - s)
        worst = max(worst, err)
        if err > 1e-6:
            fail(f"{path}: at t = {r['t']} the yaw column {yaw} is not the heading of the quaternion ({math.atan2(s, c)})")
    return f"yaw = heading of the quaternion at every row (to {worst:.1e})"


def check_rates(path, rows, dt, end, joints):
    # Between neighbouring rows, the change of each quantity must be what its rate column says
    # (trapezoidal rule): the attitude against w, w against a_rot, the yaw against yaw_rate
    # where the nose is not near vertical. Where a joint of the trajectory's pieces falls
    # within the step, w may instead change by each row's a_rot over its side of the joint: a
    # joint may join pieces whose snap differs (where flights solved apart meet, or a hover
    # begins), and a_rot, which follows the snap, jumps there (where the snap is continuous the
    # trapezoid holds).
    worst = {"w": 0.0, "a_rot": 0.0, "yaw_rate": 0.0}
    for a, b in zip(rows, rows[1:]):
        t = float(a["t"])
        qa, qb = quat(a), quat(b)
        # Relative rotation qa^-1 qb as a rotation vector in the body frame.
        w0, x0, y0, z0 = qa[0], -qa[1], -qa[2], -qa[3]
        w1, x1, y1, z1 = qb
        rw = w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1
        rx = w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1
        ry = w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1
        rz = w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1
        if rw < 0:
            rw, rx, ry, rz = -rw, -rx, -ry, -rz
        vn = math.sqrt(rx * rx + ry * ry + rz * rz)
        ang = 2 * math.atan2(vn, rw)
        rv = [ang * v / vn if vn > 0 else 0.0 for v in (rx, ry, rz)]
        wa = [float(a[f"w_{k}"]) for k in "xyz"]
        wb = [float(b[f"w_{k}"]) for k in "xyz"]
        pred = [0.5 * dt * (p + q) for p, q in zip(wa, wb)]
        err = math.dist(rv, pred)
        worst["w"] = max(worst["w"], err)
        if err > 2e-3 + 0.05 * math.hypot(*rv):
            fail(f"{path}: from t = {t} the attitude turns by {rv} rad, the body rates say {pred}")
        aa = [float(a[f"a_rot_{k}"]) for k in "xyz"]
        ab = [float(b[f"a_rot_{k}"]) for k in "xyz"]
        dw = [q - p for p, q in zip(wa, wb)]
        if end is not None and float(b["t"]) >= end - 1e-9:
            # Into the held hover: the flight stops within this step, so its rates must reach
            # the hover's (zero) within it; the hover's a_rot is zero, the flight's last need not be.
            reach = 1.5 * dt * math.hypot(*aa) + 2e-2
            if math.hypot(*wa) > reach:
                fail(f"{path}: at t = {t}, just before the hover, the body rates {wa} cannot stop within a step")
            continue
        pred = [0.5 * dt * (p + q) for p, q in zip(aa, ab)]
        err = math.dist(dw, pred)
        tb = float(b["t"])
        k = bisect.bisect_right(joints, t)
        if k < len(joints) and joints[k] < tb:
            tj = joints[k]
            split = [p * (tj - t) + q * (tb - tj) for p, q in zip(aa, ab)]
            if math.dist(dw, split) < err:
                pred, err = split, math.dist(dw, split)
        worst["a_rot"] = max(worst["a_rot"], err)
        if err > 1e-2 + 0.05 * math.hypot(*dw):
            fail(f"{path}: from t = {t} the body rates change by {dw} rad/s, a_rot says {pred}")
        Ra, Rb = rotation(qa), rotation(qb)
        if min(math.hypot(Ra[0][0], Ra[1][0]), math.hypot(Rb[0][0], Rb[1][0])) > 0.5:
            dy = wrap(float(b["yaw"]) - float(a["yaw"]))
            pred = 0.5 * dt * (float(a["yaw_rate"]) + float(b["yaw_rate"]))
            err = abs(dy - pred)
            worst["yaw_rate"] = max(worst["yaw_rate"], err)
            if err > 2e-3 + 0.05 * abs(dy):
                fail(f"{path}: from t = {t} the yaw changes by {dy} rad, yaw_rate says {pred}")
    return "rates agree with their quantities (worst step: " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()) + ")"


def check_rotors(path, rows, meta):
    # Each rotor within [0, max], and the rotor thrusts are what Euler's equation and the X
    # frame's allocation give for thrust, w and a_rot (the sidecar's vehicle).
    veh = meta["vehicle"]
    J = veh["inertia_kg_m2"]
    l = veh["arm_length_m"] / math.sqrt(2)
    k = veh["torque_ratio_m"]
    umax = veh["rotor_thrust_max_n"]
    lo, hi = math.inf, -math.inf
    for r in rows:
        w = [float(r[f"w_{a}"]) for a in "xyz"]
        al = [float(r[f"a_rot_{a}"]) for a in "xyz"]
        jw = [J[i] * w[i] for i in range(3)]
        tau = [
            J[0] * al[0] + w[1] * jw[2] - w[2] * jw[1],
            J[1] * al[1] + w[2] * jw[0] - w[0] * jw[2],
            J[2] * al[2] + w[0] * jw[1] - w[1] * jw[0],
        ]
        f = float(r["thrust"])
        a, bx, by, bz = f / 4, tau[0] / (4 * l), tau[1] / (4 * l), tau[2] / (4 * k)
        want = [a + bx - by + bz, a + bx + by - bz, a - bx + by + bz, a - bx - by - bz]
        got = [float(r[f"u_{i}"]) for i in range(1, 5)]
        if max(abs(x - y) for x, y in zip(want, got)) > 1e-6 * max(1.0, f):
            fail(f"{path}: at t = {r['t']} the rotor thrusts {got} are not those of thrust, w and a_rot ({want})")
        lo, hi = min(lo, *got), max(hi, *got)
        if min(got) < -1e-6 or max(got) > umax + 1e-6:
            fail(f"{path}: at t = {r['t']} the rotor thrusts {got} N leave [0, {umax}] N")
    return f"rotor thrusts {lo:.2f} to {hi:.2f} N within [0, {umax}]"


def check_crazyflie(pieces, path, rows):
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
    # The yaw is continuous from piece to piece, but where the thrust passes horizontal: there
    # the Crazyflie's convention (y_body = z_body x (cos yaw, sin yaw, 0)) flips by pi, and at
    # that instant no yaw gives the attitude.
    jumps = 0
    for (d, px, py, pz, ya), (_, *_, yb) in zip(polys, polys[1:]):
        gap = poly(ya, d) - yb[0]
        if abs(gap) > 1e-6:
            acc = [derivative(c, d, 2) for c in (px, py, pz)]
            up = (acc[2] + 9.81) / math.sqrt(acc[0] ** 2 + acc[1] ** 2 + (acc[2] + 9.81) ** 2)
            if abs(up) > 1e-3:
                fail(f"{path}: the yaw jumps from {poly(ya, d)} to {yb[0]} between pieces (thrust {up:.3f} from horizontal)")
            jumps += 1

    def frame(t):
        # uav_trajectory.Trajectory4D.eval: thrust = acc + g e3, z_body = thrust / |thrust|,
        # y_body = normalize(z_body x (cos yaw, sin yaw, 0)), x_body = y_body x z_body;
        # omega_z = z_body[2] * dyaw.
        for k, (dur, px, py, pz, pyaw) in enumerate(polys):
            if t <= dur or k == len(polys) - 1:
                acc = [derivative(c, t, 2) for c in (px, py, pz)]
                acc[2] += 9.81
                n = math.sqrt(sum(a * a for a in acc))
                z = [a / n for a in acc]
                yaw, dyaw = poly(pyaw, t), derivative(pyaw, t, 1)
                xw = [math.cos(yaw), math.sin(yaw), 0.0]
                y = cross(z, xw)
                ny = math.sqrt(sum(a * a for a in y))
                y = [a / ny for a in y]
                return [cross(y, z), y, z], z[2] * dyaw
            t -= dur

    # Against the full-state file, where the Crazyflie's convention carries the heading (thrust
    # at least 14.5 degrees from horizontal): the frame it builds is the flown attitude, and its
    # body yaw rate (from the frame's change) is w_z.
    worst_att, worst_wz, worst_uav, checked = 0.0, 0.0, 0.0, 0
    h = 1e-4
    for r in rows:
        t = float(r["t"])
        if t > total:
            continue
        R = rotation(quat(r))
        if abs(R[2][2]) < 0.25:
            continue
        (x, y, z), wz_uav = frame(t)
        # Angle between the frames: acos((tr(A^T B) - 1) / 2).
        tr = sum(x[i] * R[i][0] + y[i] * R[i][1] + z[i] * R[i][2] for i in range(3))
        att = math.degrees(math.acos(max(-1.0, min(1.0, (tr - 1) / 2))))
        worst_att = max(worst_att, att)
        if att > 1.0:
            fail(f"{path}: at t = {t} the Crazyflie's attitude is {att:.2f} deg from the full-state file's")
        ta, tb = max(t - h, 0.0), min(t + h, total)
        (xa, ya, _), _ = frame(ta)
        (xb, _, _), _ = frame(tb)
        # omega_z = y . dx/dt (R^T dR/dt = [w]x).
        wz = sum(y[i] * (xb[i] - xa[i]) for i in range(3)) / (tb - ta)
        err = abs(wz - float(r["w_z"]))
        worst_wz = max(worst_wz, err)
        if err > 0.05 + 0.05 * abs(float(r["w_z"])):
            fail(f"{path}: at t = {t} the Crazyflie's yaw rate is {wz:.3f} rad/s, the full-state file's w_z {r['w_z']}")
        worst_uav = max(worst_uav, abs(wz_uav - float(r["w_z"])))
        checked += 1
    return (
        f"Crazyflie CSV: {len(polys)} pieces, max position error {worst:.2e} m; at {checked} of {len(rows)} rows "
        f"its attitude within {worst_att:.2f} deg and its yaw rate within {worst_wz:.3f} rad/s of the full-state "
        f"file (uav_trajectory's own omega_z = z_2 dyaw: within {worst_uav:.3f}); the yaw jumps at {jumps} joints where the thrust passes horizontal"
    )


def cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def decode_lights(data, path):
    """A ledctrl light program (libskybrush's src/lights: opcodes of commands.h, durations a
    varint of 20 ms units as executor.cpp reads them) run to its end: [(start s, (r, g, b))]."""
    code = base64.b64decode(data, validate=True)
    pc, t, out = 0, 0.0, []

    def byte():
        nonlocal pc
        if pc >= len(code):
            fail(f"{path}: light program runs past its end")
        pc += 1
        return code[pc - 1]

    def varint():
        result, shift = 0, 0
        while True:
            b = byte()
            result |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return result

    while True:
        op = byte()
        if op == 0x00:  # END
            return out, t
        if op == 0x01:  # NOP
            continue
        if op == 0x02:  # SLEEP duration
            t += varint() * 0.02
        elif op == 0x04:  # SET_COLOR r g b duration
            rgb = (byte(), byte(), byte())
            out.append((t, rgb))
            t += varint() * 0.02
        elif op in (0x05, 0x06, 0x07):  # SET_GRAY g d, SET_BLACK d, SET_WHITE d
            g = byte() if op == 0x05 else (0 if op == 0x06 else 255)
            out.append((t, (g, g, g)))
            t += varint() * 0.02
        else:
            fail(f"{path}: light program: opcode {op:#04x} not expected in an aerodm export")


def check_skyc(drones, path, colours=None):
    """drones: each drone's pieces, in the archive's order; colours: each drone's expected
    light colour (r, g, b), or None for an archive without light programs."""
    z = zipfile.ZipFile(path)
    for info in z.infolist():
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            fail(f"{path}: {info.filename} uses compression {info.compress_type}")
    show = json.loads(z.read("show.json"))
    if show.get("version") != 1:
        fail(f"{path}: show.json version {show.get('version')}")
    val = show["settings"]["validation"]
    for k in ("maxAltitude", "maxVelocityXY", "maxVelocityZ", "maxVelocityZUp", "minDistance"):
        if not isinstance(val.get(k), (int, float)):
            fail(f"{path}: settings.validation.{k} missing")
    entries = show["swarm"]["drones"]
    if len(entries) != len(drones) or any(d["type"] != "generic" for d in entries):
        fail(f"{path}: expected {len(drones)} generic drones, found {len(entries)}")

    def referenced(ref):
        name = ref.split("#")[0]
        name = name[2:] if name.startswith("./") else name
        if not (name.endswith(".json") or name.endswith(".yaml")):
            fail(f"{path}: referenced file {name} must end in .json")
        return json.loads(z.read(name))

    show_end = max(duration(p) for p in drones)
    names, segments, worst = set(), 0, 0.0
    for k, (entry, pieces) in enumerate(zip(entries, drones)):
        settings = entry["settings"]
        name = settings.get("name")
        if not isinstance(name, str) or name in names:
            fail(f"{path}: drone {k + 1}: a name of its own, got {name!r}")
        names.add(name)
        if len(settings["home"]) != 3:
            fail(f"{path}: {name}: home must be [x, y, z]")
        traj = referenced(settings["trajectory"]["$ref"])
        if traj.get("version") != 1:
            fail(f"{path}: {name}: trajectory version {traj.get('version')}")
        pts = traj["points"]
        if any(len(p) != 3 for p in pts):
            fail(f"{path}: {name}: every point must have exactly 3 elements")
        if pts[0][2]:
            fail(f"{path}: {name}: the first point has no control points")
        if any(len(p[2]) > 2 for p in pts):
            fail(f"{path}: {name}: a segment has more than 2 control points (degree > 3)")
        ts = [p[0] for p in pts]
        if any(b <= a for a, b in zip(ts, ts[1:])):
            fail(f"{path}: {name}: point times must increase")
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

        # Over the whole show: the player holds the last point after a drone's flight ends.
        n = 4000
        end = duration(pieces)
        for i in range(n + 1):
            t = show_end * i / n
            worst = max(worst, math.dist(evaluate(t + takeoff), traj_pos(pieces, min(t, end))))
        segments += len(pts) - 1
        lights = settings.get("lights")
        if colours is None:
            continue
        if lights is None:
            fail(f"{path}: {name}: no light program")
        program = referenced(lights["$ref"])
        if program.get("version") != 1:
            fail(f"{path}: {name}: light program version {program.get('version')}")
        steps, lit_until = decode_lights(program["data"], path)
        if [rgb for _, rgb in steps] != [tuple(colours[k])]:
            fail(f"{path}: {name}: lights {steps}, expected {colours[k]} throughout")
        if lit_until < show_end:
            fail(f"{path}: {name}: lit until {lit_until} s, the show lasts {show_end} s")
    if worst > TOL:
        fail(f"{path}: position error {worst} m")
    what = f"{len(drones)} drones with their light programs, " if colours is not None else ""
    return f"Skybrush .skyc: {what}{segments} segments, max position error {worst:.2e} m"


def main():
    if len(sys.argv) >= 2 and sys.argv[1] == "--show":
        # --show SHOW.skyc, then per drone in the archive's order: TRAJ.json STATE.csv CF.csv #rrggbb
        rest = sys.argv[3:]
        if len(sys.argv) < 4 or len(rest) % 4:
            fail(__doc__)
        drones, colours = [], []
        for traj, state_csv, cf_csv, colour in zip(*[iter(rest)] * 4):
            pieces = load_trajectory(traj)
            state, rows = check_state_csv(pieces, state_csv)
            print(f"{traj}: {state}; {check_crazyflie(pieces, cf_csv, rows)}")
            drones.append(pieces)
            colours.append(tuple(int(colour.lstrip("#")[i : i + 2], 16) for i in (0, 2, 4)))
        print(check_skyc(drones, sys.argv[2], colours))
        print(f"consumers: {3 * len(drones)} passed, 0 failed")
        return
    if len(sys.argv) != 5:
        fail(__doc__)
    pieces = load_trajectory(sys.argv[1])
    state, rows = check_state_csv(pieces, sys.argv[2])
    for msg in (state, check_crazyflie(pieces, sys.argv[3], rows), check_skyc([pieces], sys.argv[4])):
        print(msg)
    print("consumers: 3 passed, 0 failed")


if __name__ == "__main__":
    main()
