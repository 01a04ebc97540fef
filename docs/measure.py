"""One pass over docs/results.md: runs every measurement and rewrites its tables.

Run it through `docs/measure.sh` (which builds first) on a quiet machine. Each section runs
its commands, keeps their raw output in `docs/results/<section>.txt`, and replaces the
text between `<!-- measure:<section> -->` and `<!-- /measure:<section> -->` in docs/results.md
with a line naming the command, the date and the machine, and the table. Timed figures are
repeated (`--repeat`, default 3) and given as median [min-max] over the repeats; counts that
do not depend on time (env steps of the deterministic sync engine) are given once.

usage: python3 docs/measure.py [--repeat N] [--only a,b] [--soak-seconds S]
sections: criterion kernels sweep compare learning-sync drift learning-ipc stay stay-variants envs pipeline envs-per-actor latency soak
"""

import argparse
import datetime
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = ROOT / "target" / "release"
RESULTS = ROOT / "docs" / "results"
FIGURES = ROOT / "docs" / "figures"
RESULTS_MD = ROOT / "docs" / "results.md"


def times(n):
    """How many runs a figure is over, in words."""
    return "once" if n == 1 else f"{n} times"


def cpu_times():
    """(busy, steal, total) jiffies of all CPUs, from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + v[4]
    steal = v[7] if len(v) > 7 else 0
    return sum(v) - idle - steal, steal, sum(v)


def idle_check(seconds=5.0):
    """Share of CPU time that was busy and stolen over `seconds` with nothing of ours running."""
    a = cpu_times()
    time.sleep(seconds)
    busy, steal, total = (y - x for x, y in zip(a, cpu_times()))
    return busy / max(total, 1), steal / max(total, 1)


QUIET = ""


class Section:
    """Collects a section's raw output and how much CPU time the hypervisor stole meanwhile."""

    def __init__(self, name):
        self.name = name
        self.log = []
        self.start = cpu_times()

    def run(self, cmd, **kw):
        shown = " ".join(str(c) for c in cmd)
        print(f"[{self.name}] $ {shown}", flush=True)
        out = subprocess.run(
            [str(c) for c in cmd], cwd=ROOT, capture_output=True, text=True, **kw
        )
        self.log.append(f"$ {shown}\n{out.stdout}{out.stderr}")
        if out.returncode != 0:
            sys.exit(f"[{self.name}] failed ({out.returncode}):\n{out.stdout}{out.stderr}")
        return out.stdout

    def stamp(self, cmd, times=""):
        _, steal, total = (b - a for a, b in zip(self.start, cpu_times()))
        day = datetime.date.today().isoformat()
        return (
            f"Measured {day} by `docs/measure.sh` (`{cmd}`{', ' + times if times else ''}) on this project's 2-core x86-64 VM "
            f"({QUIET}; {100 * steal / max(total, 1):.0f}% of CPU time stolen by the hypervisor "
            "during this section)."
        )

    def finish(self, markdown):
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / f"{self.name}.txt").write_text("\n".join(self.log))
        splice(self.name, markdown)


def splice(name, markdown):
    text = RESULTS_MD.read_text()
    begin, end = f"<!-- measure:{name} -->", f"<!-- /measure:{name} -->"
    pat = re.compile(re.escape(begin) + r"\n.*?" + re.escape(end), re.S)
    if not pat.search(text):
        sys.exit(f"docs/results.md has no {begin} ... {end} block")
    RESULTS_MD.write_text(pat.sub(lambda _: f"{begin}\n{markdown.strip()}\n{end}", text))
    print(f"[{name}] docs/results.md updated", flush=True)


def spread(values, fmt):
    """median [min-max] of `values`, each formatted by `fmt`."""
    if len(values) == 1 or min(values) == max(values):
        return fmt(values[0])
    return f"{fmt(statistics.median(values))} [{fmt(min(values))}-{fmt(max(values))}]"


def si(x):
    """1234567 -> 1.23M, 45678 -> 45.7k."""
    for div, unit in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:.3g}{unit}"
    return f"{x:.3g}"


def us(x):
    """Microseconds, 3 significant digits (no exponent)."""
    if x >= 1000:
        return f"{x:,.0f} us"
    return f"{x:.3g} us"


def ns_as_us(x):
    return us(x / 1e3)


def criterion_median_ns(group, *parts, per_element=False):
    """The median point estimate (ns) criterion saved for one benchmark (per iteration, or
    per element of its declared throughput)."""
    path = ROOT / "target" / "criterion" / group
    for p in parts:
        path = path / p
    ns = json.loads((path / "new" / "estimates.json").read_text())["median"]["point_estimate"]
    if per_element:
        ns /= json.loads((path / "new" / "benchmark.json").read_text())["throughput"]["Elements"]
    return ns


def criterion(args):
    s = Section("criterion")
    cmd = "cargo bench -p dqn-benches --bench env_and_net --bench learner -- --warm-up-time 1 --measurement-time 3"
    keys = {
        "step": ("env_step", "cartpole"),
        **{f"any_{e}": ("env_step", f"any_{e}") for e in ("cartpole", "acrobot", "mountaincar")},
        **{f"one{w}": ("qnet_forward", "one", str(w)) for w in (8, 64, 256)},
        **{f"b64_{w}": ("qnet_forward", "batch64", str(w)) for w in (8, 64, 256)},
        **{f"train{w}": ("train_step", "batch64", str(w)) for w in (64, 256)},
        "push_u": ("replay", "uniform_push", "1000000"),
        "push_p": ("replay", "per_push", "1000000"),
    }
    got = {k: [] for k in keys}
    for _ in range(args.repeat):
        s.run(cmd.split())
        for k, parts in keys.items():
            got[k].append(criterion_median_ns(*parts, per_element=parts[0] == "env_step"))
    ns = lambda x: f"{x:.3g} ns"
    t = lambda k, f: spread(got[k], f)
    rate = lambda k, per: spread([per * 1e9 / x for x in got[k]], si)
    rows = [
        ("CartPole step, random actions, with resets", t("step", ns), rate("step", 1) + " steps/s"),
        (
            "the same through `AnyEnv` (the stepper's type): CartPole / Acrobot / MountainCar",
            " / ".join(t(f"any_{e}", ns) for e in ("cartpole", "acrobot", "mountaincar")),
            " / ".join(rate(f"any_{e}", 1) for e in ("cartpole", "acrobot", "mountaincar")) + " steps/s",
        ),
        (
            "Q-network forward, 1 obs, hidden 8x8 / 64x64 / 256x256",
            " / ".join(t(f"one{w}", ns_as_us) for w in (8, 64, 256)),
            "",
        ),
        (
            "Q-network forward, batch 64, hidden 8x8 / 64x64 / 256x256",
            " / ".join(t(f"b64_{w}", ns_as_us) for w in (8, 64, 256)),
            "",
        ),
        (
            "train step, batch 64, hidden 64x64 (Double DQN, Huber, clip, Adam)",
            t("train64", ns_as_us),
            rate("train64", 1) + " updates/s",
        ),
        (
            "train step, batch 64, hidden 256x256",
            t("train256", ns_as_us),
            rate("train256", 1) + " updates/s",
        ),
        ("replay push, uniform / PER, capacity 1e6", f"{t('push_u', ns)} / {t('push_p', ns)}", ""),
    ]
    md = [s.stamp(cmd, times(args.repeat)) + " Median [min-max] of criterion's medians.", ""]
    md += ["| what | time | rate |", "|---|---|---|"]
    md += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    s.finish("\n".join(md))


def kernels(args):
    s = Section("kernels")
    cmd = "./target/release/learner bench kernels --json --learner-threads 2"
    runs = []
    for _ in range(args.repeat):
        runs.append(json.loads(s.run(cmd.split())))
    md = [
        s.stamp(cmd, times(args.repeat))
        + f" {runs[0]['machine']['cpu']} ({runs[0]['machine']['simd']})."
        + " Per call, median [min-max] over the runs of each run's median over 21 blocks;"
        + " CPU time beside wall time (of the thread; of the process for `train_step_threads`,"
        + " the train step on 2 threads).",
        "",
        "| kernel | size | wall | CPU |",
        "|---|---|---|---|",
    ]
    f = lambda x: us(x)
    for i, d in enumerate(runs[0]["detail"]):
        wall = [r["detail"][i]["timing"]["wall_us"]["median"] for r in runs]
        cpu = [r["detail"][i]["timing"]["cpu_us"]["median"] for r in runs]
        md.append(f"| {d['kernel']} | {d['size']} | {spread(wall, f)} | {spread(cpu, f)} |")
    md += ["", "| capacity | PER sample + update / uniform sample (wall) |", "|---|---|"]
    for cap in runs[0]["per_over_uniform"]:
        ratios = [r["per_over_uniform"][cap] for r in runs]
        md.append(f"| {int(cap):.0e} | {spread(ratios, lambda x: f'{x:.1f}x')} |".replace("e+0", "e"))
    small = [r["train_step_us"]["64x64"] for r in runs]
    md += ["", f"64x64 train step: {spread([1e6 / x for x in small], si)} updates/s."]
    for size in runs[0]["train_step_threads_us"]:
        ratios = [r["train_step_threads_us"][size] / r["train_step_us"][size] for r in runs]
        md += ["", f"Train step {size} on 2 threads / on one (wall): {spread(ratios, lambda x: f'{x:.2f}x')}."]
    s.finish("\n".join(md))


def sweep(args):
    s = Section("sweep")
    out_dir = Path(tempfile.mkdtemp(prefix="dqn-measure-sweep-"))
    cmd = [BIN / "learner", "sweep", "--out", out_dir / "sweep"]
    t0 = time.monotonic()
    s.run(cmd)
    took = time.monotonic() - t0
    root = out_dir / "sweep"
    for png in (root / "plots").glob("*.png"):
        shutil.copy(png, FIGURES / png.name)
    table = (root / "summary.md").read_text().strip()
    cum = {}
    for ep in (root / "dqn").glob("*/*/seed*/episodes.csv"):
        replay = ep.parts[-4]
        spec = json.loads((ep.parent / "config.json").read_text())["schedule"]
        lines = ep.read_text().splitlines()
        col = lines[0].split(",").index("return")
        cum.setdefault((spec, replay), []).append(sum(float(l.split(",")[col]) for l in lines[1:]))
    scheds = list(dict.fromkeys(row.split("|")[1].strip() for row in table.splitlines()[2:]))
    # Population standard deviation, as the summary table and the figures' bands use.
    cell = lambda v: f"{statistics.mean(v):,.0f} ± {statistics.pstdev(v):,.0f}"
    md = [
        s.stamp("learner sweep --out DIR") + f" The sweep took {took:.1f} s.",
        "",
        table,
        "",
        "Mean total reward over the 500 training episodes (the end points of the cumulative figures; "
        "mean ± sd over seeds, from the runs' `episodes.csv`):",
        "",
        "| schedule | none | uniform | PER |",
        "|---|---|---|---|",
    ]
    wall = {}
    for row in table.splitlines()[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        wall[(cells[0], cells[1])] = float(cells[-1])
    ratios = [wall[(sc, "per")] / wall[(sc, "uniform")] for sc in scheds if (sc, "per") in wall and (sc, "uniform") in wall]
    if ratios:
        md[3:3] = [
            "",
            f"PER's wall seconds per run against uniform's, per schedule: {min(ratios):.2f}-{max(ratios):.2f}x "
            f"(median {statistics.median(ratios):.2f}x; two runs at a time on the 2 cores).",
        ]
    for sc in scheds:
        if any((sc, r) in cum for r in ("none", "uniform", "per")):
            md.append(
                f"| {sc} | "
                + " | ".join(cell(cum[(sc, r)]) if (sc, r) in cum else "-" for r in ("none", "uniform", "per"))
                + " |"
            )
    shutil.rmtree(out_dir)
    s.finish("\n".join(md))


def compare(args):
    s = Section("compare")
    out_dir = Path(tempfile.mkdtemp(prefix="dqn-measure-compare-"))
    t0 = time.monotonic()
    s.run([BIN / "learner", "compare-replay", "--out", out_dir / "c"])
    took = time.monotonic() - t0
    shutil.copy(out_dir / "c" / "compare.png", FIGURES / "compare_replay.png")
    table = (out_dir / "c" / "compare.md").read_text().strip()
    shutil.rmtree(out_dir)
    s.finish(s.stamp("learner compare-replay --out DIR") + f" It took {took:.0f} s.\n\n" + table)


def learning_sync(args):
    s = Section("learning-sync")
    cmd = "cargo bench -p dqn-benches --bench learning_quality"
    # The zoo preset's lines: on one thread, then on two.
    zoo_runs = {"": [], ", 2 learner threads": []}
    rows = {}
    for _ in range(args.repeat):
        out = s.run(cmd.split())
        for name, solved, steps, secs, ups in re.findall(
            r"^(none|uniform|per)\s+(\d+/\d+)\s+(\S+)\s+(\S+)\s+(\d+)$", out, re.M
        ):
            rows.setdefault(name, []).append((solved, steps, secs, float(ups)))
        for threads, runs in zoo_runs.items():
            m = re.search(
                rf"zoo preset, seed 0{threads}: (\d+) env steps, (\d+) updates in ([\d.]+) s.*final eval ([\d.]+), solved: (\w+)",
                out,
            )
            if m:
                runs.append(m.groups())
    md = [s.stamp(cmd, times(args.repeat)) + " Seconds and updates/s: median [min-max] over the runs.", ""]
    md += [
        "| replay | solved | median env steps to solve | median wall seconds to solve | updates/s |",
        "|---|---|---|---|---|",
    ]
    for name, v in rows.items():
        secs = [float(x[2]) for x in v if x[2] != "-"]
        md.append(
            f"| {name} | {v[0][0]} | {v[0][1]} | {spread(secs, lambda x: f'{x:.2f}') if secs else '-'} "
            f"| {spread([x[3] for x in v], lambda x: f'{x:,.0f}')} |"
        )
    heads = {
        "": lambda z: f"`zoo` preset, seed 0: {z[0]} env steps and {z[1]} updates in ",
        ", 2 learner threads": lambda z: f"The same run with `--learner-threads 2`: {z[1]} updates in ",
    }
    for threads, runs in zoo_runs.items():
        if not runs:
            continue
        secs = [float(z[2]) for z in runs]
        updates = float(runs[0][1])
        md += [
            "",
            heads[threads](runs[0])
            + f"{spread(secs, lambda x: f'{x:.1f}')} s ({spread([updates / x for x in secs], lambda x: f'{x:,.0f}')} updates/s); "
            f"final 100-episode evaluation {runs[0][3]}, solved: {runs[0][4]}.",
        ]
    qcmd = [BIN / "learner", "qlearn", "--episodes", "10000", "--schedule", "exp:0.9999", "--seed", "0"]
    q_secs, q_out = [], ""
    for _ in range(args.repeat):
        qdir = Path(tempfile.mkdtemp(prefix="dqn-measure-qlearn-"))
        q_out = s.run(qcmd + ["--out", qdir / "q"])
        q_secs.append(float(re.search(r"wall seconds\s+([\d.]+)", q_out).group(1)))
        shutil.rmtree(qdir)
    steps = int(re.search(r"env steps\s+(\d+)", q_out).group(1))
    solved = re.search(r"solved \(mean100 >= 475\) (.*)", q_out)
    md += [
        "",
        f"Tabular Q-learning, `learner qlearn --episodes 10000 --schedule exp:0.9999 --seed 0`: "
        f"{steps:,} env steps in {spread(q_secs, lambda x: f'{x:.2f}')} s; the 100-episode mean "
        f"reached 475 {solved.group(1) if solved else 'never'}.",
    ]
    s.finish("\n".join(md))


# The sync rows tests/tests/results_drift.rs runs again and compares exactly.
DRIFT_RUNS = [(replay, seed) for replay in ("uniform", "per") for seed in (0, 1, 2)]


def drift(args):
    """A few runs of the deterministic sync engine, per seed, as `learner train` gives
    them: the rows the drift test checks against this build."""
    s = Section("drift")
    md = [
        s.stamp("learner train --engine sync --replay R --seed S --until-solved")
        + " Default preset, CartPole-v1: seeds 0..=2 of the learning-quality table above. "
        "These counts do not depend on timing; `tests/tests/results_drift.rs` runs the same "
        "commands and fails when they no longer give these numbers.",
        "",
        "| replay | seed | env steps to solve | episodes to solve | updates | final 100-episode eval |",
        "|---|---|---|---|---|---|",
    ]
    for replay, seed in DRIFT_RUNS:
        d = Path(tempfile.mkdtemp(prefix="dqn-measure-drift-"))
        s.run([BIN / "learner", "train", "--engine", "sync", "--replay", replay, "--seed", seed,
               "--until-solved", "--quiet", "--out", d / "r"])
        m = json.loads((d / "r" / "metrics.json").read_text())
        shutil.rmtree(d)
        solve = lambda k: "-" if m[k] is None else str(m[k])
        md.append(
            f"| {replay} | {seed} | {solve('env_steps_to_solve')} | {solve('episodes_to_solve')} "
            f"| {m['updates']} | {m['final_eval_mean_return']!r} |"
        )
    s.finish("\n".join(md))


def learning_ipc(args):
    s = Section("learning-ipc")
    md = [
        s.stamp("learner train --engine ipc --replay R --seed S --until-solved, S in 0..=9")
        + " 2 actors, default preset, one run at a time.",
        "",
        "| replay | solved | median env steps to solve | median wall seconds to solve | median batch transit p99 | median weight staleness p99 | dropped |",
        "|---|---|---|---|---|---|---|",
    ]
    for replay in ("uniform", "per"):
        steps, secs, transit, stale, dropped = [], [], [], [], 0
        for seed in range(10):
            d = Path(tempfile.mkdtemp(prefix="dqn-measure-ipc-"))
            s.run([BIN / "learner", "train", "--engine", "ipc", "--replay", replay, "--seed", seed,
                   "--until-solved", "--out", d / "r"])
            m = json.loads((d / "r" / "metrics.json").read_text())
            shutil.rmtree(d)
            if m["solved"]:
                steps.append(m["env_steps_to_solve"])
                secs.append(m["seconds_to_solve"])
            transit.append(m["batch_transit_us"]["p99"])
            stale.append(m["weight_staleness_us"]["p99"])
            dropped += m["transitions_dropped"]
        med = lambda v, f: f(statistics.median(v)) if v else "-"
        md.append(
            f"| {replay} | {len(steps)}/10 | {med(steps, lambda x: f'{x:,.0f}')} | {med(secs, lambda x: f'{x:.2f}')} "
            f"| {med(transit, us)} [{us(min(transit))}-{us(max(transit))}] "
            f"| {med(stale, us)} [{us(min(stale))}-{us(max(stale))}] | {dropped} |"
        )
    s.finish("\n".join(md))


def envs(args):
    """PER against uniform on every env (issue 14), asked again with Ape-X's parts (issue 38):
    one-step and 3-step returns x a plain and a dueling head x uniform, PER from the largest
    priority and PER from the stepper's scores. The env_study bench, once (env-step figures do
    not depend on timing; seconds are one run at a time)."""
    s = Section("envs")
    cmd = ("cargo bench -p dqn-benches --bench env_study -- --n-steps 1,3 --dueling off,on"
           " --initial max,actor --plot docs/figures")
    out = s.run(cmd.split()[:-1] + [FIGURES])
    rows = re.findall(
        r"^(\S+)\s+(uniform|per|per-actor)\s+(\d+)\s+(on|off)\s+(\d+/\d+)\s+(\S+ \[\S+\])"
        r"\s+(\S+ \[\S+\])\s+(\S+ \[\S+\])\s+([\d.]+)\s+(\S+)\s+([\d.]+)$",
        out, re.M,
    )
    if not rows:
        sys.exit("[envs] no row of the bench's output was understood: its columns changed")
    md = [s.stamp(cmd) + " Sync engine, default preset of each env (`--n-step`, `--dueling` and"
          " `--initial-priority` as given), seeds 0..=9, until solved within the preset's budget,"
          " one run at a time; median [min-max] over the seeds that solved (final return: over"
          " all seeds, the 100-episode final evaluation).", ""]
    md += [
        "| env | n-step | dueling | replay | solved | env steps to solve | seconds to solve | final return | learner us per update | / uniform | PER us per update |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env, replay, n, duel, solved, steps, secs, final, cost, ratio, per in rows:
        per_us = "-" if replay == "uniform" else f"{float(per):.0f}"
        md.append(f"| {env} | {n} | {duel} | {replay} | {solved} | {steps} | {secs} | {final} "
                  f"| {float(cost):.0f} | {ratio} | {per_us} |")
    md += ["", "![env steps to solve per env](figures/env_study.png)"]
    for name in ("cartpole", "acrobot", "mountaincar"):
        md.append(f"![evaluations per env: {name}](figures/env_study_{name}.png)")
    s.finish("\n".join(md))


def initial(args):
    """Issue 38's third goal side by side: PER's time per update (replay sample + priority
    update) with `--initial-priority max` and `actor`, same seeds and fixed budgets (so both
    take the same updates), sync engine, alternated run by run, `--repeat` rounds."""
    s = Section("initial-priority")
    cases = [("mountaincar", 40000), ("acrobot", 30000), ("cartpole", 30000)]
    got = {}
    for env, steps in cases:
        for _ in range(args.repeat):
            for seed in (0, 1, 2):
                for init in ("max", "actor"):
                    d = Path(tempfile.mkdtemp(prefix="dqn-measure-initial-"))
                    s.run([BIN / "learner", "-q", "train", "--env", env, "--engine", "sync",
                           "--replay", "per", "--initial-priority", init, "--seed", seed,
                           "--max-env-steps", steps, "--final-eval-episodes", 5,
                           "--no-tensorboard", "--out", d / "r"])
                    m = json.loads((d / "r" / "metrics.json").read_text())
                    shutil.rmtree(d)
                    per = (m["replay_sample"]["sum"] + m["replay_update"]["sum"]) / max(1, m["updates"])
                    got.setdefault((env, init), []).append((per, m["train_step"]["sum"] / max(1, m["updates"]), m["updates"]))
    cmd = ("learner train --env E --engine sync --replay per --initial-priority max|actor --seed S"
           " --max-env-steps N, S in 0..=2")
    md = [s.stamp(cmd) + f" {args.repeat} rounds of the 3 seeds, max and actor alternated run by run;"
          " median [min-max] over the runs.", "",
          "| env | env steps | updates | PER us per update, max | PER us per update, actor | actor / max | train step us, max / actor |",
          "|---|---|---|---|---|---|---|"]
    for env, steps in cases:
        a, b = got[(env, "max")], got[(env, "actor")]
        pa, pb = [x[0] for x in a], [x[0] for x in b]
        ma, mb = statistics.median(pa), statistics.median(pb)
        ta, tb = statistics.median([x[1] for x in a]), statistics.median([x[1] for x in b])
        md.append(f"| {env} | {steps:,} | {a[0][2]:,} | {ma:.2f} [{min(pa):.2f}-{max(pa):.2f}] "
                  f"| {mb:.2f} [{min(pb):.2f}-{max(pb):.2f}] | {mb / ma:.2f}x | {ta:.0f} / {tb:.0f} |")
    s.finish("\n".join(md))


def stay(args):
    """Issue 16's goals: the sync bench (both presets, both replays, a figure), then the ipc
    engine at 1M env steps with 2 actors, one run at a time."""
    s = Section("stay")
    cmd = "cargo bench -p dqn-benches --bench stay_solved -- --plot docs/figures"
    # cargo runs a bench in its package's directory: give the figure directory whole.
    out = s.run(cmd.split()[:-1] + [FIGURES])
    rows = re.findall(
        r"^(uniform|per)\s+(before|after)\s+([\d.]+), ([\d.]+)\s+(\d+)/(\d+)\s+(\S+)\s+(\d+)/\d+\s+(\S+)$",
        out, re.M,
    )
    md = [s.stamp(cmd) + " Sync engine, seeds 100..=109, 300,000 env steps, two runs at a time "
          "(env-step figures do not depend on timing).", ""]
    md += [
        "| replay | preset | evaluations >= 475 after the first solve (median over seeds, worst seed) "
        "| final 100-episode eval >= 475 | median env steps to first solve | solved within 50k | median best eval |",
        "|---|---|---|---|---|---|---|",
    ]
    for replay, preset, stayed, worst, fin, n, solve, within, best in rows:
        md.append(f"| {replay} | {preset} | {float(stayed):.2f} ({float(worst):.2f}) | {fin}/{n} "
                  f"| {solve} | {within}/{n} | {best} |")
    md += ["", "ipc engine, `learner train --engine ipc --replay R --seed S --max-env-steps 1000000`, "
           "S in 100..=109, 2 actors, default preset, one run at a time:", "",
           "| replay | evaluations >= 475 after the first solve (median, worst) | final 100-episode eval >= 475 "
           "| median env steps to first solve | solved within 50k | median wall seconds | dropped |",
           "|---|---|---|---|---|---|---|"]
    for replay in ("uniform", "per"):
        stayed, final, solve, secs, dropped = [], [], [], [], 0
        for seed in range(100, 110):
            d = Path(tempfile.mkdtemp(prefix="dqn-measure-stay-"))
            s.run([BIN / "learner", "train", "--engine", "ipc", "--replay", replay, "--seed", seed,
                   "--max-env-steps", "1000000", "--out", d / "r"])
            m = json.loads((d / "r" / "metrics.json").read_text())
            shutil.rmtree(d)
            stayed.append(m["evals_at_threshold_after_first_solve"] or 0.0)
            final.append(m["final_eval_mean_return"])
            if m["env_steps_to_solve"] is not None:
                solve.append(m["env_steps_to_solve"])
            secs.append(m["wall_seconds"])
            dropped += m["transitions_dropped"]
        md.append(
            f"| {replay} | {statistics.median(stayed):.2f} ({min(stayed):.2f}) | {sum(f >= 475 for f in final)}/10 "
            f"| {f'{statistics.median(solve):,.0f}' if solve else '-'} | {sum(x <= 50000 for x in solve)}/10 "
            f"| {statistics.median(secs):.0f} | {dropped} |"
        )
    s.finish("\n".join(md))


# The default preset with one of its parts taken out (issue 16), uniform replay.
STAY_VARIANTS = [
    ("new default preset", []),
    ("without the terminal reserve (`--terminal-reserve 0`)", ["--terminal-reserve", "0"]),
    ("one learning rate throughout (`--solved-lr-scale 1`)", ["--solved-lr-scale", "1"]),
    ("a 50,000-transition buffer (`--buffer-size 50000`)", ["--buffer-size", "50000"]),
    (
        "only the wider network (`--terminal-reserve 0 --solved-lr-scale 1 --buffer-size 50000`)",
        ["--terminal-reserve", "0", "--solved-lr-scale", "1", "--buffer-size", "50000"],
    ),
    ("the 64x64 network (`--hidden 64,64 --train-frequency 4`)", ["--hidden", "64,64", "--train-frequency", "4"]),
]


def stay_variants(args):
    """What each part of the default preset is worth for staying solved: the sync engine,
    uniform replay, seeds 100..=109 (and the new preset on held-out seeds 200..=209), two
    runs at a time. Env-step figures: they do not depend on timing."""
    s = Section("stay-variants")
    cmd = "learner train --engine sync --seed S --max-env-steps 300000 --quiet [flags]"
    md = [
        s.stamp(cmd) + " Uniform replay, S in 100..=109, two runs at a time.",
        "",
        "| variant | evaluations >= 475 after the first solve (median) | final eval >= 475 | median env steps to solve |",
        "|---|---|---|---|",
    ]
    rows = STAY_VARIANTS + [("held-out seeds 200..=209", None)]
    for name, flags in rows:
        seeds = range(200, 210) if flags is None else range(100, 110)
        root = Path(tempfile.mkdtemp(prefix="dqn-measure-variants-"))
        procs = []
        results = []
        for seed in seeds:
            d = root / str(seed)
            argv = [str(BIN / "learner"), "train", "--engine", "sync", "--seed", str(seed),
                    "--max-env-steps", "300000", "--quiet", "--no-tensorboard", "--out", str(d)]
            argv += flags or []
            pr = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            procs.append((d, argv, pr))
            if len(procs) == 2 or seed == seeds[-1]:
                for d, argv, pr in procs:
                    _, err = pr.communicate()
                    s.log.append(f"$ {' '.join(argv)}\n{err}")
                    if pr.returncode != 0:
                        sys.exit(f"[stay-variants] failed ({pr.returncode}): {err}")
                    results.append(json.loads((d / "metrics.json").read_text()))
                procs = []
        shutil.rmtree(root)
        stayed = [m["evals_at_threshold_after_first_solve"] or 0.0 for m in results]
        final = sum((m["final_eval_mean_return"] or 0) >= 475 for m in results)
        solve = [m["env_steps_to_solve"] for m in results if m["env_steps_to_solve"] is not None]
        print(f"[stay-variants] {name}", flush=True)
        md.append(
            f"| {name} | {statistics.median(stayed):.2f} | {final}/{len(results)} "
            f"| {f'{statistics.median(solve):,.0f}' if solve else '-'} |"
        )
    s.finish("\n".join(md))


def pipeline(args):
    s = Section("pipeline")
    counts = ",".join(["1,2,4,8,16,32"] * args.repeat)
    cmd = f"learner bench pipeline --actors {counts} --seconds 8 --plot docs/figures"
    out = s.run([BIN / "learner", *cmd.split()[1:]])
    md = [
        s.stamp(cmd)
        + f" Actors and learner share the 2 cores; each count measured {args.repeat} times, alternating;"
        " median [min-max] over them.",
        "",
        "| load | actors | env steps/s | updates/s | transit p50 | transit p99 | policy lag p99 |",
        "|---|---|---|---|---|---|---|",
    ]
    rows = {}
    dropped = 0
    # load, actors, env steps/s, per local, per remote, updates/s, transit p50, p99,
    # credit rtt p99, weights rtt p99, lag p50, lag p99, dropped
    for load, actors, env, _, _, ups, t50, t99, _, _, _, lag99, drop in re.findall(
        r"^(ingest|train)\s+(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+(\d+)us\s+(\d+)us\s+(\S+)\s+(\S+)\s+(\d+)\s+(\d+)\s+(\d+)$", out, re.M
    ):
        rows.setdefault((load, int(actors)), []).append(
            (float(env), float(ups), float(t50), float(t99), float(lag99))
        )
        dropped += int(drop)
    for (load, actors), v in rows.items():
        col = lambda i, f: spread([r[i] for r in v], f)
        whole = lambda x: f"{x:,.0f}"
        md.append(
            f"| {load} | {actors} | {col(0, si)} | {col(1, whole)} | {col(2, whole)} us"
            f" | {col(3, whole)} us | {col(4, whole)} |"
        )
    if not rows:
        sys.exit("[pipeline] no row of the bench's output was understood: its columns changed")
    md += ["", f"Transitions dropped over all {sum(len(v) for v in rows.values())} rows: {dropped}."]
    s.finish("\n".join(md))


def envs_per_actor(args):
    """Ingest with K envs per actor (one batched forward pass for the K observations),
    1 and 2 actors, at batch sizes that give the batched pass room."""
    s = Section("envs-per-actor")
    cmd = "learner bench pipeline --actors 1,2 --load ingest --seconds 6 --envs-per-actor K --actor-batch B"
    md = [
        s.stamp(cmd, times(args.repeat)) + " Ingest only; median [min-max] over the runs.",
        "",
        "| K | B | 1 actor, env steps/s | 2 actors, env steps/s |",
        "|---|---|---|---|",
    ]
    pattern = re.compile(r"^ingest\s+(\d+)\s+(\d+)\s", re.M)
    for k, b in ((1, 64), (16, 64), (16, 256), (32, 512), (64, 1024)):
        rates = {1: [], 2: []}
        for _ in range(args.repeat):
            out = s.run([BIN / "learner", "bench", "pipeline", "--actors", "1,2", "--load", "ingest",
                         "--seconds", "6", "--envs-per-actor", k, "--actor-batch", b])
            for actors, rate in pattern.findall(out):
                rates[int(actors)].append(float(rate))
        md.append(f"| {k} | {b} | {spread(rates[1], si)} | {spread(rates[2], si)} |")
    s.finish("\n".join(md))


def latency(args):
    s = Section("latency")
    exe = BIN / "ipc_latency"
    cases = [(w, n, False) for w in ("busy", "event", "pipe") for n in (0, 2)]
    cases += [(w, 0, True) for w in ("event", "pipe")]
    md = [
        s.stamp("ipc_latency --wait W --neighbours N --iterations 20000") + " The pinned rows ran under `taskset -c 0`."
        + f" One way (half the round trip) of a 64-transition batch (4,096 bytes); median [min-max] over {args.repeat} runs.",
        "",
        "| waiting | busy neighbour processes | CPUs | p50 | p99 | p99.9 | max |",
        "|---|---|---|---|---|---|---|",
    ]
    names = {"busy": "busy polling", "event": "iceoryx2 event", "pipe": "pipe (kernel wake-up only)"}
    for wait, n, pinned in cases:
        got = []
        for _ in range(args.repeat):
            cmd = [exe, "--wait", wait, "--neighbours", n, "--iterations", 20000]
            out = s.run((["taskset", "-c", "0"] if pinned else []) + cmd)
            m = re.search(r"p50 ([\d.]+) us\s+p90 [\d.]+ us\s+p99 ([\d.]+) us\s+p99.9 ([\d.]+) us\s+max ([\d.]+) us", out)
            got.append([float(x) for x in m.groups()])
        cols = [spread([g[i] for g in got], us) for i in range(4)]
        md.append(f"| {names[wait]} | {n} | {'1 (both sides pinned to CPU 0)' if pinned else '2'} | " + " | ".join(cols) + " |")
    s.finish("\n".join(md))


def soak(args):
    s = Section("soak")
    cmd = ["cargo", "run", "--release", "-p", "dqn-benches", "--bin", "soak", "--", "--seconds", args.soak_seconds]
    d = Path(tempfile.mkdtemp(prefix="dqn-measure-soak-"))
    out = s.run(cmd + ["--out", d / "soak"])
    shutil.rmtree(d)
    # The summary is every line after the periodic samples (which start with spaces).
    lines = out.splitlines()
    last = max((i for i, l in enumerate(lines) if l.startswith(" ")), default=-1)
    summary = "\n".join(lines[last + 1 :])
    s.finish(s.stamp(" ".join(str(c) for c in cmd)) + "\n\n```text\n" + summary + "\n```")


SECTIONS = {
    "criterion": criterion,
    "kernels": kernels,
    "sweep": sweep,
    "compare": compare,
    "learning-sync": learning_sync,
    "drift": drift,
    "learning-ipc": learning_ipc,
    "stay": stay,
    "stay-variants": stay_variants,
    "envs": envs,
    "initial-priority": initial,
    "pipeline": pipeline,
    "envs-per-actor": envs_per_actor,
    "latency": latency,
    "soak": soak,
}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="runs of each timed measurement")
    ap.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections")
    ap.add_argument("--soak-seconds", type=int, default=600)
    ap.add_argument("--anyway", action="store_true", help="measure even if the machine is busy")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    only = args.only.split(",")
    unknown = [o for o in only if o not in SECTIONS]
    if unknown:
        ap.error(f"unknown sections {unknown}; known: {', '.join(SECTIONS)}")
    global QUIET
    busy, steal = idle_check()
    QUIET = f"{100 * busy:.0f}% of its CPU time busy in the 5 s before the pass"
    print(f"before the pass: {QUIET}, {100 * steal:.0f}% stolen", flush=True)
    if busy > 0.15 and not args.anyway:
        sys.exit("the machine is busy (over 15% of CPU time in 5 s): measure on a quiet one, or pass --anyway")
    for name in only:
        SECTIONS[name](args)


main()
