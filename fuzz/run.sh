#!/usr/bin/env bash
# Runs fuzz targets in turn, JOBS at a time, each for SECONDS (libFuzzer's fork mode), with the report's limits: a
# hang is an input over 1 s (-timeout=1), out of memory over 2 GiB (-rss_limit_mb, also the
# largest single allocation). The corpus grows in corpus/NAME; crashes land in artifacts/NAME/;
# logs/NAME.log ends with libFuzzer's final statistics.
#   fuzz/run.sh SECONDS JOBS [NAME ...]      (from anywhere; builds first)
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-600}; jobs=${2:-2}; shift 2 || true
names=("$@")
if [ ${#names[@]} -eq 0 ]; then names=($(ls fuzz_targets | sed 's/\.rs$//')); fi
cargo +nightly fuzz build -O -s none >/dev/null
bin=target/x86_64-unknown-linux-gnu/release
mkdir -p logs
run_one() {
  local n=$1
  mkdir -p "artifacts/$n" "corpus/$n"
  # Fork mode: a crash, hang or out-of-memory is kept in artifacts/ and the run goes on.
  nice -n 5 "$bin/$n" "corpus/$n" -fork=1 -ignore_crashes=1 -ignore_timeouts=1 -ignore_ooms=1 \
    -max_total_time="$secs" -timeout=1 -rss_limit_mb=2048 -artifact_prefix="artifacts/$n/" \
    > "logs/$n.log" 2>&1 || true
  echo "$n: $(grep -E '^#[0-9]+: cov' "logs/$n.log" | tail -n 1), $(ls "artifacts/$n" | wc -l) artifacts"
}
export -f run_one; export secs bin
printf '%s\n' "${names[@]}" | xargs -P "$jobs" -I{} bash -c 'run_one {}'
