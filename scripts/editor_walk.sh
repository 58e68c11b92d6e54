#!/usr/bin/env bash
# The live-editing walk of issue 35, as a new user would make it, under Xvfb at 1280 × 800:
# a new factory routine, five targets clicked in the top view, a maneuver for each (M), then
# the third target dragged, the fourth rerolled (R) and the reroll undone (Ctrl+Z). Screenshots
# of each step go to OUT (default /tmp/aerodm-walk), with the editor's frame log (frames.csv:
# seconds, frame ms, planning) and its captures while planning (cap/).
# Needs: Xvfb, xdotool, x11-apps (xwd), imagemagick (convert); a release build of aerodm.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-/tmp/aerodm-walk}"
BIN="${BIN:-${CARGO_TARGET_DIR:-$HOME/.cache/aerodm-target}/release/aerodm}"
mkdir -p "$OUT/cap" "$OUT/config"
# A settings folder of its own: no recovery offer or recent files from earlier runs (they move
# the panels, and the clicks with them).
export XDG_CONFIG_HOME="$OUT/config"
export DISPLAY="${DISPLAY_NUM:-:77}"
Xvfb "$DISPLAY" -screen 0 1280x800x24 >"$OUT/xvfb.log" 2>&1 &
XVFB=$!
trap 'kill $EDITOR $XVFB 2>/dev/null || true' EXIT
sleep 2
AERODM_FRAME_LOG="$OUT/frames.csv" AERODM_CAPTURE="$OUT/cap" AERODM_CAPTURE_EVERY=3 \
  "$BIN" edit --scene factory >"$OUT/editor.log" 2>&1 &
EDITOR=$!
win=""
for _ in $(seq 60); do
  win=$(xdotool search --name aerodm 2>/dev/null | head -1 || true)
  [ -n "$win" ] && break
  sleep 1
done
[ -n "$win" ] || { echo "no editor window"; exit 1; }
sleep 10
xdotool windowsize "$win" 1280 800
xdotool windowfocus "$win"
shot() { xwd -root -silent | convert xwd:- "$OUT/$1.png"; }
# Mouse and keys slowly enough for a few frames a second under software rendering.
click() { xdotool mousemove "$1" "$2"; sleep 0.4; xdotool mousedown 1; sleep 0.4; xdotool mouseup 1; sleep 1.2; }
key() { xdotool keydown "$1"; sleep 0.35; xdotool keyup "$1"; sleep 0.8; }
# Waits until the planner is idle (the frame log's last column).
idle() {
  sleep 5
  for _ in $(seq 120); do
    [ "$(tail -1 "$OUT/frames.csv" | cut -d, -f3)" = "0" ] && return
    sleep 5
  done
}
xdotool mousemove 800 300
key 1 # top view
shot 0_open
# Five targets along the pipe rack; the i-th gets the library's i-th maneuver.
i=0
for xy in "680 300" "750 300" "840 300" "910 300" "975 300"; do
  i=$((i + 1))
  click $xy
  for _ in $(seq $i); do key m; done
done
shot 1_placed
sleep 45
shot 2_generating
idle
shot 3_flyable
# Drag the third target about 1 m.
xdotool mousemove 840 300; sleep 0.5; xdotool mousedown 1; sleep 0.5
for y in 303 306 309 312; do xdotool mousemove 840 $y; sleep 0.4; done
sleep 0.3; xdotool mouseup 1; sleep 2
shot 4_dragged
idle
shot 5_dragged_flyable
# Select the fourth (a click on its marker) and reroll it.
click 910 300
key r
sleep 1.5
shot 6_rerolled
idle
shot 7_rerolled_flyable
# Undo the reroll: the dragged routine's flight again, from the cache.
xdotool keydown ctrl keydown z; sleep 0.3; xdotool keyup z keyup ctrl; sleep 1
shot 8_undone
echo "screenshots and frames.csv in $OUT"
