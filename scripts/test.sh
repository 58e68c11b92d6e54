#!/usr/bin/env bash
# The test command of the README: lints and tests, for the core alone (no Bevy) and with the
# default features. One build profile (release: the optimizer tests are numeric), and a target
# folder outside the clone so a warm machine reuses its build.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/aerodm-target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
cargo fmt --check
cargo clippy --release --locked --all-targets --no-default-features -- -D warnings
cargo clippy --release --locked --all-targets -- -D warnings
cargo test --release --locked --no-default-features
cargo test --release --locked
