//! Soak test of the multi-process engine (not run in CI): one `learner train --engine ipc`
//! with 2 actors for a fixed time, sampling the processes' resident memory and the
//! shared-memory files every few seconds, then reading the run's drop counts.
//!
//! `cargo build --release && cargo run --release -p dqn-benches --bin soak -- --seconds 600`

use clap::Parser;
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
struct Args {
    /// Length of the run.
    #[arg(long, default_value_t = 600.0)]
    seconds: f64,
    /// Seconds between samples.
    #[arg(long, default_value_t = 10.0)]
    every: f64,
    /// Run directory (kept: metrics.json, soak.csv).
    #[arg(long, default_value = "runs/soak")]
    out: PathBuf,
}

/// Resident set size of `pid` in KiB, from /proc (None once it has exited).
fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// Processes whose command line contains `needle`.
fn pids_with(needle: &str) -> Vec<u32> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()))
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains(needle))
                .unwrap_or(false)
        })
        .collect()
}

/// Names and total size of the files in /dev/shm.
fn shm() -> (BTreeSet<String>, u64) {
    let mut names = BTreeSet::new();
    let mut bytes = 0;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            names.insert(e.file_name().to_string_lossy().into_owned());
            bytes += e.metadata().map(|m| m.len()).unwrap_or(0);
        }
    }
    (names, bytes)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    if !(args.seconds > 0.0 && args.every > 0.0) {
        eprintln!("error: --seconds and --every must be > 0");
        std::process::exit(2);
    }
    let learner = std::env::current_exe()?.with_file_name("learner");
    if !learner.is_file() {
        eprintln!(
            "error: {} not found; run `cargo build --release` first",
            learner.display()
        );
        std::process::exit(2);
    }
    let run_id = format!("soak{}", std::process::id());
    let (shm_before, shm_bytes_before) = shm();
    let mut child = Command::new(&learner)
        .args(["train", "--engine", "ipc", "--actors", "2"])
        .args([
            "--max-env-steps",
            "100000000000",
            "--eval-every",
            "100000000",
        ])
        .args(["--max-seconds", &args.seconds.to_string()])
        .args(["--run-id", &run_id, "--out"])
        .arg(&args.out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let start = Instant::now();
    let mut csv = String::from("seconds,learner_rss_kib,actors_rss_kib,shm_files,shm_bytes\n");
    println!(
        "{:>8} {:>14} {:>14} {:>10} {:>12}",
        "seconds", "learner RSS", "actors RSS", "shm files", "shm MiB"
    );
    let mut samples: Vec<(f64, u64)> = Vec::new();
    let mut shm_max = 0usize;
    loop {
        std::thread::sleep(Duration::from_secs_f64(args.every));
        if child.try_wait()?.is_some() {
            break;
        }
        let t = start.elapsed().as_secs_f64();
        let l = rss_kib(child.id()).unwrap_or(0);
        let a: u64 = pids_with(&format!("--run\0{run_id}\0"))
            .into_iter()
            .filter_map(rss_kib)
            .sum();
        let (names, bytes) = shm();
        let new = names.difference(&shm_before).count();
        shm_max = shm_max.max(new);
        samples.push((t, l));
        csv.push_str(&format!("{t:.1},{l},{a},{new},{bytes}\n"));
        println!(
            "{t:>8.0} {:>11} KiB {:>11} KiB {new:>10} {:>12.1}",
            l,
            a,
            bytes.saturating_sub(shm_bytes_before) as f64 / (1 << 20) as f64
        );
    }
    let status = child.wait()?;
    std::fs::write(args.out.join("soak.csv"), csv)?;
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(args.out.join("metrics.json"))?)?;
    let quarter = samples.len() / 4;
    let (early, late) = (
        samples.get(quarter).map_or(0, |s| s.1),
        samples.last().map_or(0, |s| s.1),
    );
    println!("learner exit            {status}");
    println!(
        "env steps               {} ({:.0}/s), {} updates",
        m["env_steps"],
        m["env_steps_per_second"].as_f64().unwrap_or(0.0),
        m["updates"]
    );
    println!(
        "transitions             {} sent, {} received, {} dropped, {} rejected",
        m["transitions_sent"],
        m["transitions_received"],
        m["transitions_dropped"],
        m["transitions_rejected"]
    );
    println!(
        "learner RSS             {early} KiB at a quarter of the run, {late} KiB at the end ({:+.2}%)",
        100.0 * (late as f64 - early as f64) / early.max(1) as f64
    );
    let (after, _) = shm();
    println!(
        "shared-memory files     at most {shm_max} during the run, {} left after it",
        after.difference(&shm_before).count()
    );
    Ok(())
}
