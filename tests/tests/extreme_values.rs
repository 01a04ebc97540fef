//! Every numeric flag of every subcommand, given extreme values, under an address-space
//! limit: a clear refusal (exit 2, the flag named), never a panic, an abort or an
//! allocation the machine cannot give, and nothing written.

use integration_tests::{Scratch, bin};
use std::os::unix::process::CommandExt;
use std::process::{Command, Output};

/// The address space each command may map: far below what the extremes would need.
const ADDRESS_SPACE: u64 = 4 << 30;

/// Values no numeric flag accepts (u64::MAX, 2^128, overflowing, NaN, negative).
const EXTREMES: [&str; 5] = [
    "18446744073709551615",
    "340282366920938463463374607431768211456",
    "1e400",
    "nan",
    "-1",
];

fn run(name: &str, args: &[String]) -> Output {
    let mut command = Command::new(bin(name));
    command.args(args);
    // SAFETY: setrlimit is async-signal-safe and touches nothing of the parent.
    unsafe {
        command.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: ADDRESS_SPACE,
                rlim_max: ADDRESS_SPACE,
            };
            libc::setrlimit(libc::RLIMIT_AS, &lim);
            Ok(())
        });
    }
    command.output().expect("binary starts")
}

/// Runs `base + [flag, value]` and checks the refusal; `out` must not be created.
fn refused(name: &str, base: &[&str], flag: &str, value: &str, out: Option<&str>) {
    let mut args: Vec<String> = base.iter().map(|s| s.to_string()).collect();
    args.push(flag.into());
    args.push(value.into());
    let o = run(name, &args);
    let err = String::from_utf8_lossy(&o.stderr);
    let what = format!("{name} {} => {:?}: {err}", args.join(" "), o.status);
    assert_eq!(o.status.code(), Some(2), "{what}");
    assert!(!err.contains("panicked"), "{what}");
    assert!(err.contains(flag.trim_start_matches('-')), "{what}");
    if let Some(out) = out {
        assert!(!std::path::Path::new(out).exists(), "{what}: wrote {out}");
    }
}

#[test]
fn learner_train_refuses_every_extreme_value() {
    let tmp = Scratch::new("extreme-train");
    let out = tmp.join("run");
    let base = ["train", "--out", out.as_str()];
    // Every numeric flag; a seed takes any u64 and a learning rate any finite positive
    // number (too large ones diverge, which the run catches), so they are checked apart.
    let flags = [
        "--hidden",
        "--gamma",
        "--n-step",
        "--batch-size",
        "--buffer-size",
        "--learning-starts",
        "--train-frequency",
        "--gradient-steps",
        "--target-update",
        "--tau",
        "--max-grad-norm",
        "--max-env-steps",
        "--max-episodes",
        "--max-seconds",
        "--eval-every",
        "--eval-episodes",
        "--final-eval-episodes",
        "--checkpoint-every",
        "--learner-threads",
        "--per-alpha",
        "--per-beta0",
        "--actors",
        "--actor-batch",
        "--envs-per-actor",
        "--weights-every",
        "--rate-error-buffer",
        "--queue-depth",
        "--credit-window",
        "--credit-lead",
        "--actor-restarts",
        "--actor-stall-timeout",
        "--wait-for-actors",
        "--wait-timeout",
        "--progress-every",
        "--join-slots",
    ];
    for flag in flags {
        for v in EXTREMES {
            refused("learner", &base, flag, v, Some(&out));
        }
    }
    for flag in [
        "--batch-size",
        "--buffer-size",
        "--train-frequency",
        "--gradient-steps",
        "--target-update",
        "--max-env-steps",
        "--max-episodes",
        "--max-seconds",
        "--eval-every",
        "--eval-episodes",
        "--final-eval-episodes",
        "--checkpoint-every",
        "--learner-threads",
        "--actor-batch",
        "--envs-per-actor",
        "--weights-every",
        "--queue-depth",
        "--credit-window",
        "--tau",
        "--actor-stall-timeout",
        "--wait-timeout",
        "--progress-every",
        "--hidden",
        "--n-step",
    ] {
        refused("learner", &base, flag, "0", Some(&out));
    }
    refused("learner", &base, "--n-step", "11", Some(&out));
    refused(
        "learner",
        &base,
        "--initial-priority",
        "largest",
        Some(&out),
    );
    refused("learner", &base, "--dueling", "maybe", Some(&out));
    refused("learner", &base, "--envs-per-actor", "257", Some(&out));
    refused("learner", &base, "--join-slots", "257", Some(&out));
    let ipc = ["train", "--out", out.as_str(), "--engine", "ipc"];
    refused(
        "learner",
        &[&ipc[..], &["--actors", "0"]].concat(),
        "--join-slots",
        "0",
        Some(&out),
    );
    refused(
        "learner",
        &[&ipc[..], &["--join-slots", "200"]].concat(),
        "--actors",
        "57",
        Some(&out),
    );
    refused("learner", &base, "--learner-threads", "257", Some(&out));
    for v in ["1e400", "nan", "-1", "0"] {
        refused("learner", &base, "--learning-rate", v, Some(&out));
    }
    for v in ["18446744073709551616", "-1", "nan"] {
        refused("learner", &base, "--seed", v, Some(&out));
    }
    // Sizes that parse but need more memory than any machine here has.
    refused(
        "learner",
        &base,
        "--buffer-size",
        "1000000000000",
        Some(&out),
    );
    refused("learner", &base, "--hidden", "100000,100000", Some(&out));
    // The largest seed is a seed like any other.
    let ok = run(
        "learner",
        &[
            "train",
            "--engine",
            "sync",
            "--seed",
            "18446744073709551615",
            "--max-env-steps",
            "1500",
            "--final-eval-episodes",
            "2",
            "--out",
            &tmp.join("seed"),
        ]
        .map(String::from),
    );
    assert!(ok.status.success(), "{ok:?}");
}

#[test]
fn the_study_commands_refuse_every_extreme_value() {
    let tmp = Scratch::new("extreme-study");
    let out = tmp.join("out");
    let sweep = ["sweep", "--out", out.as_str()];
    for flag in [
        "--episodes",
        "--max-env-steps",
        "--seeds",
        "--qlearn-episodes",
        "--jobs",
    ] {
        for v in EXTREMES.iter().chain(&["0"]) {
            refused("learner", &sweep, flag, v, Some(&out));
        }
    }
    let compare = ["compare-replay", "--out", out.as_str()];
    for flag in ["--seeds", "--capacities", "--max-env-steps", "--actors"] {
        for v in EXTREMES.iter().chain(&["0"]) {
            refused("learner", &compare, flag, v, Some(&out));
        }
    }
    refused(
        "learner",
        &compare,
        "--capacities",
        "1000000000000",
        Some(&out),
    );
    let qlearn = ["qlearn", "--out", out.as_str()];
    for flag in ["--episodes", "--alpha", "--gamma", "--bins"] {
        for v in EXTREMES {
            refused("learner", &qlearn, flag, v, Some(&out));
        }
    }
    refused(
        "learner",
        &qlearn,
        "--bins",
        "18446744073709551615,18446744073709551615,18446744073709551615,18446744073709551615",
        Some(&out),
    );
    let csv = tmp.join("returns.csv");
    let evaluate = ["evaluate", out.as_str(), "--csv", csv.as_str()];
    for flag in ["--episodes", "--seed"] {
        for v in EXTREMES {
            if flag == "--seed" && v.parse::<u64>().is_ok() {
                continue;
            }
            refused("learner", &evaluate, flag, v, Some(&csv));
        }
    }
    refused("learner", &evaluate, "--episodes", "0", Some(&csv));
    refused("learner", &evaluate, "--episodes", "100001", Some(&csv));
    let bench = ["bench", "pipeline"];
    for flag in ["--actors", "--seconds", "--actor-batch", "--envs-per-actor"] {
        for v in EXTREMES.iter().chain(&["0"]) {
            refused("learner", &bench, flag, v, None);
        }
    }
    let widths = ["bench", "pipeline", "--load", "ingest"];
    for v in EXTREMES.iter().chain(&["0", "4097", "4,0"]) {
        refused("learner", &widths, "--obs-dims", v, None);
    }
    // The width rows are ingest only.
    refused("learner", &["bench", "pipeline"], "--obs-dims", "4", None);
    let kernels = ["bench", "kernels"];
    for flag in ["--blocks", "--block-ms", "--seed", "--learner-threads"] {
        for v in EXTREMES.iter().chain(&["0"]) {
            if flag == "--seed" && v.parse::<u64>().is_ok() {
                continue;
            }
            refused("learner", &kernels, flag, v, None);
        }
    }
    for v in EXTREMES.iter().chain(&["0", "4097", "4,0"]) {
        refused("learner", &kernels, "--obs-dims", v, None);
    }
    // A refused bench prints nothing but the error: the table starts only once every
    // row is valid.
    let o = run(
        "learner",
        &["bench", "pipeline", "--actors", "1,300"].map(String::from),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

#[test]
fn the_actor_refuses_every_extreme_value() {
    let base = ["--run", "nobody", "--index", "0", "--connect-timeout", "0"];
    for flag in [
        "--batch-size",
        "--envs-per-actor",
        "--hidden",
        "--connect-timeout",
        "--send-timeout",
        "--generation",
        "--priority-gamma",
    ] {
        for v in EXTREMES {
            refused("actor", &base, flag, v, None);
        }
    }
    for v in EXTREMES {
        refused(
            "actor",
            &["--run", "nobody", "--connect-timeout", "0"],
            "--index",
            v,
            None,
        );
    }
    refused("actor", &base, "--hidden", "100000,100000", None);
    for v in ["0", "257"] {
        refused("actor", &base, "--envs-per-actor", v, None);
    }
    // The default batch of 64 is not whole rounds of 3 envs.
    refused("actor", &base, "--envs-per-actor", "3", None);
}
