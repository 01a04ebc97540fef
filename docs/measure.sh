#!/usr/bin/env bash
# Re-measures docs/results.md in one pass and rewrites its tables in place (and the
# figures in docs/figures, the raw output in docs/results). Run it on a quiet machine:
# nothing else building or running. Takes about 80 minutes on 2 cores with the defaults.
#   docs/measure.sh [--repeat N] [--only criterion,kernels,sweep,compare,learning-sync,drift,learning-ipc,stay,stay-variants,envs,initial-priority,pipeline,envs-per-actor,latency,soak] [--soak-seconds S]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace --bins
cargo bench -p dqn-benches --no-run
exec python3 docs/measure.py "$@"
