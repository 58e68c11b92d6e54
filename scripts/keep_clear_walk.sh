#!/usr/bin/env bash
# Keep clear of each other (issue 39) as a user would try it, under Xvfb at 1280 × 800: the
# three-drone factory show opened with the shipped model proposing; every drone planned; the
# separation violation the check finds (the model's wing within 1.21 m of the leader) clicked;
# then "Keep clear of each other" in the drones panel: every drone generated again in the
# list's order, each among the flights before it. Screenshots to OUT (default
# /tmp/aerodm-keep-clear), with the frame log (frames.csv).
# Needs: Xvfb, xdotool, x11-apps (xwd), imagemagick (convert); a release build.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
OUT="${OUT:-/tmp/aerodm-keep-clear}"
BIN="${BIN:-${CARGO_TARGET_DIR:-$HOME/.cache/aerodm-target}/release/aerodm}"
rm -rf "$OUT"
export DISPLAY="${DISPLAY_NUM:-:78}"
. scripts/walk_lib.sh
sed "s#\"scene\": *\"factory\"#\"scene\": \"$ROOT/scenes/factory.json\"#" assets/shows/factory3.json >"$OUT/factory3.json"
walk_start "$OUT/factory3.json"
idle
shot keep_clear_0_planned
# The violation line under the closest pair (the time cursor goes there), then the button
# under it.
click 150 155
click 81 175
sleep 3
shot show_keep_clear_running
idle
shot show_keep_clear_done
echo "screenshots and frames.csv in $OUT"
