#!/usr/bin/env bash
# Python actor rates beside a Rust actor, in one learner run each (default preset,
# CartPole-v1, training as usual): a Python actor with 1, 16 and 64 Gymnasium envs joins
# slot 1 of a run whose spawned Rust actor is slot 0. Prints each actor's env steps/s
# and the learner's ingest. Needs target/py-venv (see README) and a release build.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${STEPS:-200000}
PY=${DQN_PY_ACTOR_PYTHON:-target/py-venv/bin/python}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
echo "Rust actor and Python actor, $STEPS env steps each run (0 Python envs: the Rust actor alone)"
printf '| Python envs | Rust actor env steps/s | Python actor env steps/s | Python share | learner ingest env steps/s | updates/s | transitions lost |\n|---|---|---|---|---|---|---|\n'
for k in 0 1 16 64; do
    run="pyrate-$$-$k"
    ./target/release/learner train --run-id "$run" --actors 1 --max-env-steps "$STEPS" \
        --out "$out/$k" --no-tensorboard >/dev/null 2>&1 &
    lp=$!
    if [ "$k" -gt 0 ]; then
        PYTHONPATH=python "$PY" -m dqn_shm.cli --run "$run" --index 1 --num-envs "$k" 2>/dev/null
    fi
    wait "$lp"
    "$PY" - "$out/$k/metrics.json" "$k" <<'PYEOF'
import json, sys
m = json.load(open(sys.argv[1]))
a = {x["index"]: x for x in m["actors"]}
r, p = a[0], a.get(1)
rate = f"{p['env_steps_per_second']:.0f}" if p else "-"
share = f"{p['transitions_received'] / max(1, m['transitions_received']):.2f}" if p else "-"
print(f"| {sys.argv[2]} | {r['env_steps_per_second']:.0f} | {rate} | {share} | "
      f"{m['env_steps_per_second']:.0f} | {m['updates_per_second']:.0f} | "
      f"{m['transitions_dropped']} |")
PYEOF
done
echo
echo "Time from kill -9 of the learner to the Python actor's exit (5 runs, seconds):"
for i in 1 2 3 4 5; do
    run="pykill-$$-$i"
    ./target/release/learner train --run-id "$run" --actors 1 --max-env-steps 100000000 \
        --out "$out/kill$i" --no-tensorboard >/dev/null 2>&1 &
    lp=$!
    PYTHONPATH=python "$PY" -m dqn_shm.cli --run "$run" --index 1 2>"$out/kill$i.log" &
    pp=$!
    until grep -q "claimed slot" "$out/kill$i.log" 2>/dev/null; do sleep 0.05; done
    sleep 1
    t0=$(date +%s.%N)
    kill -9 "$lp"
    wait "$pp" || true
    t1=$(date +%s.%N)
    wait "$lp" 2>/dev/null || true
    python3 -c "print(f'{$t1 - $t0:.2f}')"
done
