#!/usr/bin/env bash
# The multi-drone walk of issue 39, as a new user would make it, under Xvfb at 1280 × 800: the
# three-drone factory show (a leader with five maneuvers, its mirror image, a copy 4 m to its
# right 1 s later) opened in the editor with the shipped model proposing; every drone planned
# (the leader live, the copies after it in the background); the separation violation the check
# finds clicked (the time cursor goes there); the wing selected (its flight shown at once),
# moved 1 m further right and, as that is not enough, flown 3 s later instead of 1 s; played;
# exported as a show folder; the folder read back by the consumer checks. Screenshots of each
# step go to OUT (default /tmp/aerodm-show-walk), with the frame log (frames.csv: seconds,
# frame ms, live planning, other drones planning).
# Needs: Xvfb, xdotool, x11-apps (xwd), imagemagick (convert), python3; a release build.
# (scripts/keep_clear_walk.sh clears the same violation with Keep clear of each other instead.)
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
OUT="${OUT:-/tmp/aerodm-show-walk}"
BIN="${BIN:-${CARGO_TARGET_DIR:-$HOME/.cache/aerodm-target}/release/aerodm}"
rm -rf "$OUT"
export DISPLAY="${DISPLAY_NUM:-:79}"
. scripts/walk_lib.sh
# The show in a folder of its own (its export goes beside it), its venue by absolute path.
sed "s#\"scene\": *\"factory\"#\"scene\": \"$ROOT/scenes/factory.json\"#" assets/shows/factory3.json >"$OUT/factory3.json"
walk_start "$OUT/factory3.json"
idle
shot show_1_planned
# The violation line under the closest pair: the time cursor goes to it.
click 150 155
shot show_2_violation
# The wing: its flight is shown at once (the show's planning made it).
click 90 97
sleep 2
shot show_3_wing_selected
# 1 m further right (offset y −5 m): planned again, still too close elsewhere.
typein 116 258 "minus 5"
idle
shot show_4_moved
# 3 s later instead of 1 s: only the post-processing runs again (the frames are kept).
typein 82 300 "3"
idle
shot show_5_delayed
# Played from the start for 12 s.
xdotool mousemove 800 300
key Home
key space
sleep 12
shot show_6_playing
key space
# Exported as a show folder (Ctrl+E, the bar opens on one beside the show; Export).
xdotool keydown ctrl; key e; xdotool keyup ctrl
sleep 2
shot show_7_export_bar
click 30 78
for _ in $(seq 60); do [ -f "$OUT/factory3_export/show.skyc" ] && break; sleep 2; done
sleep 3
shot show_8_exported
colours=$(python3 -c "import json; print(' '.join(d['colour'] for d in json.load(open('$OUT/factory3.json'))['drones']))")
args=()
i=0
for name in lead mirror wing; do
  i=$((i + 1))
  c=$(echo "$colours" | cut -d' ' -f$i)
  args+=("$OUT/factory3_export/$name.traj.json" "$OUT/factory3_export/$name.csv" "$OUT/factory3_export/$name.cf.csv" "$c")
done
python3 tests/consumers/check_exports.py --show "$OUT/factory3_export/show.skyc" "${args[@]}" | tail -3
echo "screenshots and frames.csv in $OUT"
