#!/usr/bin/env bash
# The test command of the README: formatting, the module graph's layering, lints of both feature
# sets (the core alone, without Bevy, and the default features), then every test once. One build
# profile (release: the optimizer tests are numeric), and a target folder outside the clone so a
# warm machine reuses its build. The core-only set is a build check (clippy of every target): its
# tests are the library's own, which the default-feature run runs.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/aerodm-target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
step() { printf '== %s (%s)\n' "$*" "$(date +%T)"; }
step fmt
cargo fmt --check
step module graph
python3 scripts/module_graph.py >/dev/null || python3 scripts/module_graph.py
step clippy, core only
cargo clippy --release --locked --all-targets --no-default-features -- -D warnings
step clippy, default features
cargo clippy --release --locked --all-targets -- -D warnings
step tests
cargo test --release --locked
step done
