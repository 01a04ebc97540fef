//! `learner sweep`, `learner plot` and `learner compare-replay`, run as real processes.

use integration_tests::{KillOnDrop, Scratch, bin, episodes_without_wall, learner, signal};
use std::path::Path;

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.starts_with(PNG_MAGIC) && bytes.len() > 5_000,
        "{} is not a drawn PNG ({} bytes)",
        path.display(),
        bytes.len()
    );
}

fn stdout(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn sweep(out: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "sweep",
        "--out",
        out,
        "--seeds",
        "2",
        "--episodes",
        "15",
        "--schedule",
        "exp:0.999",
        "--schedule",
        "exp:0.9999",
        "--schedule",
        "linear:25000",
        "--schedule",
        "log:10",
        "--schedule",
        "inverse:0.003",
        "--schedule",
        "sin:0.9999:0.5",
        "--qlearn-episodes",
        "40",
        "--jobs",
        "2",
    ];
    args.extend_from_slice(extra);
    learner(&args)
}

#[test]
fn sweep_runs_the_grid_in_parallel_draws_every_figure_and_resumes() {
    let tmp = Scratch::new("sweep");
    let out = tmp.join("s");
    let first = sweep(&out, &[]);
    assert!(first.status.success(), "{first:?}");
    // 6 schedules x 3 replays x 2 seeds + 2 tabular runs.
    assert!(
        stdout(&first).contains("38 runs, 0 already finished, 38 run now"),
        "{}",
        stdout(&first)
    );
    for png in [
        "qlearn_reward.png",
        "exp_cumulative.png",
        "schedules_cumulative.png",
        "replay_comparison.png",
        "per_schedules.png",
    ] {
        assert_png(&Path::new(&out).join("plots").join(png));
    }
    let csv = std::fs::read_to_string(format!("{out}/summary.csv")).expect("summary.csv");
    assert_eq!(csv.lines().count(), 1 + 6 * 3 + 1, "{csv}");
    assert!(csv.contains("sin:0.9999:0.5,per,2,"), "{csv}");
    let md = std::fs::read_to_string(format!("{out}/summary.md")).expect("summary.md");
    assert!(md.contains("| exp:0.9999 | tabular |"), "{md}");

    // Parallel runs are as deterministic as single ones: a rerun gives the same episodes.
    let cell = format!("{out}/dqn/per/linear_25000/seed1");
    let before = episodes_without_wall(&cell);
    std::fs::remove_file(format!("{cell}/metrics.json")).expect("remove metrics.json");
    let again = sweep(&out, &[]);
    assert!(again.status.success(), "{again:?}");
    assert!(
        stdout(&again).contains("38 runs, 37 already finished, 1 run now"),
        "{}",
        stdout(&again)
    );
    assert_eq!(episodes_without_wall(&cell), before);

    // Other settings in the same directory are refused, not mixed in.
    let other = sweep(&out, &["--max-env-steps", "999"]);
    assert_eq!(other.status.code(), Some(2), "{other:?}");
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(err.contains("other settings"), "{err}");

    // `plot` redraws from the directories alone.
    std::fs::remove_dir_all(format!("{out}/plots")).expect("remove plots");
    let plot = learner(&["plot", &out]);
    assert!(plot.status.success(), "{plot:?}");
    assert_png(&Path::new(&out).join("plots/replay_comparison.png"));
}

#[test]
fn bad_sweep_and_plot_input_is_a_usage_error() {
    let tmp = Scratch::new("sweep-bad");
    for args in [
        vec!["sweep", "--seeds", "0"],
        vec!["sweep", "--episodes", "0"],
        vec!["sweep", "--jobs", "0", "--out", &tmp.join("j")],
        vec!["sweep", "--schedule", "exp:2"],
        vec!["sweep", "--replays", "fancy"],
        vec!["plot", &tmp.join("nothing-here")],
        vec!["compare-replay", "--seeds", "0"],
        vec!["compare-replay", "--capacities", "10"],
    ] {
        let o = learner(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {o:?}");
        assert!(!o.stderr.is_empty(), "{args:?} says nothing");
    }
}

#[test]
fn compare_replay_pairs_uniform_and_per_in_both_engines() {
    let tmp = Scratch::new("compare");
    let out = tmp.join("c");
    let o = learner(&[
        "compare-replay",
        "--seeds",
        "1",
        "--capacities",
        "2000,5000",
        "--max-env-steps",
        "3000",
        "--out",
        &out,
    ]);
    assert!(o.status.success(), "{o:?}");
    let runs = std::fs::read_to_string(format!("{out}/compare_runs.csv")).expect("runs csv");
    assert_eq!(runs.lines().count(), 1 + 2 * 2 * 2, "{runs}");
    // Equal env steps give equal updates for both replays in the sync engine.
    let sync_updates: Vec<&str> = runs
        .lines()
        .filter(|l| l.contains(",sync,"))
        .map(|l| l.split(',').nth(4).expect("updates column"))
        .collect();
    assert_eq!(sync_updates.len(), 4);
    assert!(sync_updates.iter().all(|u| *u == sync_updates[0]), "{runs}");
    let md = std::fs::read_to_string(format!("{out}/compare.md")).expect("compare.md");
    assert_eq!(
        md.lines().filter(|l| l.starts_with("| 2000 ")).count(),
        2,
        "{md}"
    );
    // compare.json: the table's rows, one object per (engine, capacity), the ratio
    // columns consistent with each other.
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{out}/compare.json")).expect("compare.json"),
    )
    .expect("compare.json parses");
    let rows = json.as_array().expect("a list");
    assert_eq!(rows.len(), 4, "{json}");
    for r in rows {
        assert!(
            ["sync", "ipc"].contains(&r["engine"].as_str().expect("engine")),
            "{r}"
        );
        assert!(
            [2000, 5000].contains(&r["capacity"].as_u64().expect("capacity")),
            "{r}"
        );
        let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k}: {r}"));
        let (lo, mid, hi) = (
            f("per_uniform_ratio_min"),
            f("per_uniform_ratio_median"),
            f("per_uniform_ratio_max"),
        );
        assert!(lo > 0.0 && lo <= mid && mid <= hi, "{r}");
        assert!(f("per_seconds_per_1k_updates") > 0.0 && f("uniform_seconds_per_1k_updates") > 0.0);
    }
    assert_png(&Path::new(&out).join("compare.png"));
}

/// Finished DQN runs under a sweep directory: those whose metrics.json does not say a
/// signal stopped them.
fn finished_runs(root: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.join("dqn")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "metrics.json")
                && !std::fs::read_to_string(&p)
                    .is_ok_and(|t| t.contains("\"stop_reason\": \"interrupted\""))
            {
                out.push(d.clone());
            }
        }
    }
    out
}

#[test]
fn an_interrupted_sweep_keeps_only_whole_runs_and_resumes() {
    let tmp = Scratch::new("sweep-int");
    let out = tmp.join("s");
    // Six PER runs of about 2 s each: the signal lands while runs are in flight.
    let args = [
        "sweep",
        "--out",
        &out,
        "--seeds",
        "3",
        "--episodes",
        "500",
        "--schedule",
        "exp:0.999",
        "--schedule",
        "log:10",
        "--replays",
        "per",
        "--no-qlearn",
        "--jobs",
        "2",
    ];
    let mut child = std::process::Command::new(bin("learner"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("sweep starts");
    let start = std::time::Instant::now();
    while finished_runs(Path::new(&out)).is_empty() {
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "no run finished"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    signal(child.id(), libc::SIGINT);
    let status = child.wait().expect("reap");
    assert_eq!(status.code(), Some(130), "an interrupted sweep exits 130");
    let done = finished_runs(Path::new(&out));
    assert!(done.len() < 6, "the sweep finished before the signal");
    for d in &done {
        let rows = episodes_without_wall(&d.to_string_lossy()).len();
        assert_eq!(
            rows,
            501,
            "{}: a partial run was marked finished",
            d.display()
        );
    }
    let again = learner(&args);
    assert!(again.status.success(), "{again:?}");
    assert!(
        stdout(&again).contains(&format!("6 runs, {} already finished", done.len())),
        "{}",
        stdout(&again)
    );
}

/// Processes whose command line holds `--run <prefix>...`: actors of matching runs.
fn processes_with_run_prefix(prefix: &str) -> Vec<u32> {
    let needle = format!("--run\0{prefix}");
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()))
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| String::from_utf8_lossy(&c).contains(&needle))
        })
        .collect()
}

/// compare-replay runs sync and ipc runs in turn in one process; a Ctrl-C during an ipc
/// run that follows an earlier ipc run and a later sync run stops it at once.
#[test]
fn ctrl_c_during_compare_replays_second_ipc_phase_stops_it_at_once() {
    let tmp = Scratch::new("compare-int");
    let out = tmp.join("c");
    let mut child = KillOnDrop(
        std::process::Command::new(bin("learner"))
            .args([
                "compare-replay",
                "--seeds",
                "1",
                "--capacities",
                "2000,10000",
                "--max-env-steps",
                "60000",
                "--out",
                &out,
            ])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("compare-replay starts"),
    );
    let ipc_episodes = format!("{out}/ipc/cap10000/uniform/seed0/episodes.csv");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&ipc_episodes).map_or(0, |t| t.lines().count()) < 5 {
        assert!(
            start.elapsed() < std::time::Duration::from_secs(300),
            "the second ipc phase never started"
        );
        assert!(
            matches!(child.0.try_wait(), Ok(None)),
            "compare-replay ended before its second ipc phase"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    for earlier in ["ipc/cap2000/per/seed0", "sync/cap10000/per/seed0"] {
        let m = integration_tests::metrics(&format!("{out}/{earlier}"));
        assert_eq!(m["stop_reason"], "budget", "{earlier} ran to its end first");
    }
    signal(child.0.id(), libc::SIGINT);
    let signalled = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.0.try_wait().expect("wait") {
            break s;
        }
        assert!(
            signalled.elapsed() < std::time::Duration::from_secs(60),
            "compare-replay ignored Ctrl-C during its ipc runs"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    let took = signalled.elapsed();
    eprintln!("compare-replay exited {took:?} after Ctrl-C");
    assert_eq!(status.code(), Some(130));
    assert!(
        took < std::time::Duration::from_secs(3),
        "took {took:?} to stop"
    );
    let prefix = format!("cmp{}-", child.0.id());
    assert!(
        processes_with_run_prefix(&prefix).is_empty(),
        "actors outlived compare-replay"
    );
}

#[test]
fn compare_replay_resumes_and_refuses_other_settings_in_its_directory() {
    let tmp = Scratch::new("compare-resume");
    let out = tmp.join("c");
    let args = [
        "compare-replay",
        "--seeds",
        "1",
        "--capacities",
        "2000",
        "--engines",
        "sync",
        "--max-env-steps",
        "2500",
        "--out",
        &out,
    ];
    let first = learner(&args);
    assert!(first.status.success(), "{first:?}");
    assert!(
        stdout(&first).contains("2 runs, 0 already finished, 2 run now"),
        "{}",
        stdout(&first)
    );
    let metrics =
        std::fs::read(format!("{out}/sync/cap2000/per/seed0/metrics.json")).expect("finished run");
    let again = learner(&args);
    assert!(again.status.success(), "{again:?}");
    assert!(
        stdout(&again).contains("2 runs, 2 already finished, 0 run now"),
        "{}",
        stdout(&again)
    );
    assert_eq!(
        std::fs::read(format!("{out}/sync/cap2000/per/seed0/metrics.json")).expect("kept"),
        metrics,
        "a finished run is kept, not run again"
    );
    let mut other = args.to_vec();
    other[8] = "3000";
    let refused = learner(&other);
    assert_eq!(refused.status.code(), Some(2), "{refused:?}");
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("holds a study with other settings"),
        "{refused:?}"
    );
}

#[test]
fn curves_draw_grouped_runs_say_what_each_reached_and_never_overwrite() {
    let tmp = Scratch::new("curves");
    let runs: Vec<String> = (0..2)
        .map(|seed| {
            let dir = tmp.join(&format!("run{seed}"));
            let out = learner(&[
                "train",
                "--engine",
                "sync",
                "--seed",
                &seed.to_string(),
                "--max-env-steps",
                "6000",
                "--no-tensorboard",
                "-q",
                "--out",
                &dir,
            ]);
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            dir
        })
        .collect();
    let png = tmp.join("curves.png");
    let group = format!("uniform={},{}", runs[0], runs[1]);
    let args = [
        "curves", "--out", &png, "--group", &group, "--every", "500", "--window", "10", "--target",
        "20",
    ];
    let out = learner(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_png(Path::new(&png));
    let text = stdout(&out);
    for run in &runs {
        let line = text
            .lines()
            .find(|l| l.contains(run.as_str()))
            .unwrap_or_else(|| panic!("no line for {run}: {text}"));
        assert!(line.starts_with("uniform"), "{line}");
    }
    // An existing figure is not overwritten; a bad group or a directory without episodes
    // is a usage error.
    let before = std::fs::read(&png).expect("png");
    let again = learner(&args);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("is not overwritten"));
    assert_eq!(std::fs::read(&png).expect("png"), before);
    let other = tmp.join("other.png");
    for bad in ["uniform", &format!("x={}", tmp.join("nothing"))] {
        let out = learner(&["curves", "--out", &other, "--group", bad]);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{bad}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(!Path::new(&other).exists());
    }
}
