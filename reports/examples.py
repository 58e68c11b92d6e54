"""Figure of the optimized example problems (reports/examples.png).

Reproduce:
    for p in power_loop barrel_roll split_s; do
      cargo run --release -- optimize assets/problems/$p.json -o /tmp/$p.json --overwrite
    done
    python3 reports/examples.py /tmp    # needs numpy and matplotlib
"""
import json
import sys
from math import factorial

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

G = 9.81
folder = sys.argv[1] if len(sys.argv) > 1 else "/tmp"
names = ["power_loop", "barrel_roll", "split_s"]
fig, axes = plt.subplots(len(names), 3, figsize=(15, 11))
for row, name in enumerate(names):
    d = json.load(open(f"{folder}/{name}.json"))
    lim = d["vehicle"]
    ts, P, V, A, J = [], [], [], [], []
    t0 = 0.0
    for piece in d["trajectory"]["pieces"]:
        c = np.array(piece["coeffs"])
        for tl in np.linspace(0, piece["duration"], 200):
            def der(k0):
                return sum(c[k] * factorial(k) / factorial(k - k0) * tl ** (k - k0) for k in range(k0, len(c)))
            ts.append(t0 + tl)
            P.append(der(0)); V.append(der(1)); A.append(der(2)); J.append(der(3))
        t0 += piece["duration"]
    P, V, A, J = map(np.array, (P, V, A, J))
    tau = A + np.array([0, 0, G])
    f = np.linalg.norm(tau, axis=1)
    z = tau / f[:, None]
    zdot = (J - z * np.sum(z * J, 1)[:, None]) / f[:, None]
    ax = axes[row][0]
    ax.plot(P[:, 0], P[:, 2], label="path, side view (x-z)")
    ax.plot(P[:, 0], P[:, 1], label="path, top view (x-y)", alpha=0.6)
    wps = np.array([p["coeffs"][0] for p in d["trajectory"]["pieces"]])
    ax.plot(wps[:, 0], wps[:, 2], "ko", ms=4, label="waypoints")
    step = 25
    ax.quiver(P[::step, 0], P[::step, 2], z[::step, 0], z[::step, 2], color="r", scale=15, width=0.004, label="body z (x-z)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z or y (m)")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(name.replace("_", " "))
    ax = axes[row][1]
    ax.plot(ts, f, label="thrust (m/s²)")
    ax.plot(ts, np.linalg.norm(V, axis=1), label="speed (m/s)")
    ax.plot(ts, z[:, 2] * 5, label="5 × body z·e3")
    ax.axhline(lim["thrust_max"], ls="--", c="gray", lw=0.8)
    ax.axhline(lim["thrust_min"], ls="--", c="gray", lw=0.8)
    ax.axhline(-5, ls=":", c="gray", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7)
    ax.set_title("thrust, speed, inverted flight")
    ax = axes[row][2]
    ax.plot(ts, np.linalg.norm(zdot, axis=1), label="|ω_xy| = |ż| (rad/s)")
    ax.axhline(lim["omega_xy_max"], ls="--", c="gray", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7)
    ax.set_title("roll/pitch rate")
plt.tight_layout()
plt.savefig("reports/examples.png", dpi=72)
