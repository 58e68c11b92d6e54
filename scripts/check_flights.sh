#!/usr/bin/env bash
# What a drone receives, checked as its consumers read it: the example problems (`aerodm
# optimize`) and the shipped routines (`aerodm plan`: the editor's planning), each exported as the
# full-state CSV, the Crazyflie CSV and the Skybrush .skyc, and every export through
# tests/consumers/check_exports.py (which shares no code with aerodm). Prints one line per flight;
# exits non-zero if any fails. Usage: scripts/check_flights.sh [OUT_DIR] (default /tmp/aerodm-flights).
set -uo pipefail
cd "$(dirname "$0")/.."
bin="${AERODM:-${CARGO_TARGET_DIR:-$HOME/.cache/aerodm-target}/release/aerodm}"
out="${1:-/tmp/aerodm-flights}"
mkdir -p "$out"
failed=0
check() {
  local name="$1" traj="$2"
  for f in "csv csv" "crazyflie cf.csv" "skyc skyc"; do
    set -- $f
    "$bin" export "$traj" --format "$1" -o "$out/$name.$2" --overwrite 2>"$out/$name.$2.log" || { echo "$name: export $1 failed: $(tail -1 "$out/$name.$2.log")"; failed=1; return; }
  done
  if python3 tests/consumers/check_exports.py "$traj" "$out/$name.csv" "$out/$name.cf.csv" "$out/$name.skyc" >"$out/$name.check" 2>&1; then
    echo "$name: passed"; sed 's/^/  /' "$out/$name.check"
  else
    echo "$name: FAILED"; sed 's/^/  /' "$out/$name.check"; failed=1
  fi
}
for p in assets/problems/*.json; do
  name="$(basename "$p" .json)"
  "$bin" optimize "$p" -o "$out/$name.traj.json" --overwrite 2>"$out/$name.log" || { echo "$name: optimize failed: $(tail -1 "$out/$name.log")"; failed=1; continue; }
  check "$name" "$out/$name.traj.json"
done
for r in tests/data/routines/*.json; do
  name="$(basename "$r" .json)"
  "$bin" plan "$r" -o "$out/$name.traj.json" --report "$out/$name.report.json" --overwrite 2>"$out/$name.log" || { echo "$name: plan failed: $(grep FAILED "$out/$name.log" | head -3)"; failed=1; [ -f "$out/$name.traj.json" ] || continue; }
  check "$name" "$out/$name.traj.json"
done
exit $failed
