#!/usr/bin/env bash
# Python actor rates beside a Rust actor, one learner run each (default preset,
# CartPole-v1, training as usual): a Python actor with 1, 16 and 64 Gymnasium envs joins
# slot 1 of a run whose spawned Rust actor is slot 0 (0 envs: the Rust actor alone).
# Each count runs REPEATS times, alternating; prints the median [min-max] of each actor's
# env steps/s, the Python actor's share, the learner's ingest and updates/s, and then the
# time from kill -9 of the learner to the Python actor's exit. Needs the test venv that
# scripts/test makes (target/test-venv; DQN_PY_ACTOR_PYTHON picks another Python) and a
# release build; run it on a quiet machine.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${STEPS:-200000}
REPEATS=${REPEATS:-3}
PY=${DQN_PY_ACTOR_PYTHON:-target/test-venv/bin/python}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
for r in $(seq "$REPEATS"); do
    for k in 0 1 16 64; do
        run="pyrate-$$-$k-$r"
        ./target/release/learner train --run-id "$run" --actors 1 --max-env-steps "$STEPS" \
            --out "$out/$k-$r" --no-tensorboard >/dev/null 2>&1 &
        lp=$!
        if [ "$k" -gt 0 ]; then
            PYTHONPATH=python "$PY" -m dqn_shm.cli --run "$run" --index 1 --num-envs "$k" 2>/dev/null
        fi
        wait "$lp"
    done
done
echo "Rust actor and Python actor, $STEPS env steps a run, $REPEATS runs a row: median [min-max]"
"$PY" - "$out" "$REPEATS" <<'PYEOF'
import json, statistics, sys
out, repeats = sys.argv[1], int(sys.argv[2])

def cell(values, fmt):
    if not values:
        return "-"
    return f"{fmt(statistics.median(values))} [{fmt(min(values))}-{fmt(max(values))}]"

k_fmt = lambda v: f"{v / 1000:.1f}k"
print("| Python envs | Rust actor env steps/s | Python actor env steps/s | Python share | learner ingest env steps/s | updates/s | transitions lost |")
print("|---|---|---|---|---|---|---|")
for k in (0, 1, 16, 64):
    rows = [json.load(open(f"{out}/{k}-{r}/metrics.json")) for r in range(1, repeats + 1)]
    rust, py, share = [], [], []
    for m in rows:
        a = {x["index"]: x for x in m["actors"]}
        rust.append(a[0]["env_steps_per_second"])
        if 1 in a:
            py.append(a[1]["env_steps_per_second"])
            share.append(a[1]["transitions_received"] / max(1, m["transitions_received"]))
    lost = sum(m["transitions_dropped"] for m in rows)
    print(f"| {k if k else '0 (Rust alone)'} | {cell(rust, k_fmt)} | {cell(py, k_fmt)} | "
          f"{cell(share, lambda v: f'{v:.2f}')} | {cell([m['env_steps_per_second'] for m in rows], k_fmt)} | "
          f"{cell([m['updates_per_second'] for m in rows], lambda v: f'{v:,.0f}')} | {lost} |")
PYEOF
echo
printf "Time from kill -9 of the learner to the Python actor's exit, s:"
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
    printf " %s" "$(python3 -c "print(f'{$t1 - $t0:.2f}')")"
done
echo
