#!/usr/bin/env bash
# The long test tier: every test the README's `cargo test --workspace --release` leaves out — the tests
# marked #[ignore = "long: …"] (full property counts, every fixed campaign finding, the testbed in real
# time and at speed 20, the bench, the Slurm test, the browser test, a long `cmt sim`) — then the
# fault-injection cases of scripts/faults/run_all.sh (every one; with --ci the CI subset).
# The `tool_*` tests are tools driven by environment variables, not tests: skipped.
#
#   scripts/test_long.sh [--ci]
#
# Needs root for the Slurm test (scripts/slurm_local.sh installs and starts a single-node Slurm), tmux
# for the terminal tests, chromium for the browser test (each says SKIP when missing, unless
# CMT_REQUIRE_TMUX=1 / CMT_REQUIRE_CHROMIUM=1), python3 for the checker.
set -euo pipefail
cd "$(dirname "$0")/.."
ci=()
[ "${1:-}" = "--ci" ] && ci=(--ci)
cargo test --workspace --release -- --ignored --skip tool_
bash scripts/faults/run_all.sh "${ci[@]}"
