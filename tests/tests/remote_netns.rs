//! Two hosts on one machine: the learner and a remote actor in two network namespaces
//! joined by a veth pair, each process under its own mount namespace with a tmpfs on
//! /dev/shm and /tmp/iceoryx2, so that nothing is shared but the link. Through a
//! bandwidth limit (tc tbf) and random packet loss (nftables) no transition may be lost;
//! a partition past the lease is noticed on both sides and a new actor rejoins after it.
//!
//! Needs root, `ip`, `tc`, `nft` (Debian's nftables; `.ci/run` installs it) and `unshare`,
//! so cargo ignores these tests unless asked (`--include-ignored`): `scripts/test` asks
//! where those are present and counts them as skipped, with the reason, where they are not
//! (under CI their absence fails it). Run without them, each test fails saying what is
//! missing. The addresses (198.18.0.0/30, the benchmarking range) exist only
//! inside the two namespaces; every namespace and process a test made is removed when it
//! ends, also when it fails. `DQN_NETNS_RATE` (default 50mbit) and
//! `DQN_NETNS_LOSS_PERMILLE` (default 10) set the link for the lossy test.

use integration_tests::{
    Credentials, KillOnDrop, Scratch, actor_stats, bin, metrics, serial, signal, unique_run_id,
    wait_exit, wait_for_line,
};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(180);
const LEARNER_ADDR: &str = "198.18.0.1";
const ACTOR_ADDR: &str = "198.18.0.2";

/// Runs a setup command; its failure is a failure of the test's set-up, with its stderr.
fn sh(cmd: &[&str]) -> Result<(), String> {
    let out = Command::new(cmd[0])
        .args(&cmd[1..])
        .output()
        .map_err(|e| format!("{}: {e}", cmd.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{}: {}",
            cmd.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Why these tests cannot run here, if they cannot.
fn missing_prerequisite() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root (network namespaces need it)".into());
    }
    for tool in ["ip", "tc", "nft", "unshare"] {
        let found = Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !found {
            return Some(format!("`{tool}` is not installed"));
        }
    }
    None
}

/// Fails the test, saying what is missing, unless it can run here.
fn require_prerequisites() {
    if let Some(why) = missing_prerequisite() {
        panic!("this test needs root, ip, tc, nft and unshare, but {why}");
    }
}

/// Two network namespaces joined by a veth pair; removed (with every process in them)
/// when dropped.
struct Hosts {
    learner: String,
    actor: String,
}

impl Hosts {
    fn new(tag: &str) -> Self {
        let id = std::process::id();
        let hosts = Self {
            learner: format!("dqn{tag}{id}l"),
            actor: format!("dqn{tag}{id}a"),
        };
        let (l, a) = (hosts.learner.as_str(), hosts.actor.as_str());
        let steps: Vec<Vec<&str>> = vec![
            vec!["ip", "netns", "add", l],
            vec!["ip", "netns", "add", a],
            vec![
                "ip", "link", "add", "vl", "netns", l, "type", "veth", "peer", "name", "va",
                "netns", a,
            ],
            vec!["ip", "-n", l, "addr", "add", "198.18.0.1/30", "dev", "vl"],
            vec!["ip", "-n", a, "addr", "add", "198.18.0.2/30", "dev", "va"],
            vec!["ip", "-n", l, "link", "set", "vl", "up"],
            vec!["ip", "-n", a, "link", "set", "va", "up"],
            vec!["ip", "-n", l, "link", "set", "lo", "up"],
            vec!["ip", "-n", a, "link", "set", "lo", "up"],
        ];
        for step in steps {
            if let Err(e) = sh(&step) {
                panic!("setting up the namespaces: {e}");
            }
        }
        hosts
    }

    /// Limits each side's sending to `rate` and drops `permille` of its packets at random.
    fn degrade(&self, rate: &str, permille: u32) {
        for (ns, dev, peer) in [
            (&self.learner, "vl", ACTOR_ADDR),
            (&self.actor, "va", LEARNER_ADDR),
        ] {
            let drop = format!("{permille}");
            let steps: Vec<Vec<&str>> = vec![
                vec![
                    "tc", "-n", ns, "qdisc", "add", "dev", dev, "root", "tbf", "rate", rate,
                    "burst", "64kb", "latency", "100ms",
                ],
                vec![
                    "ip", "netns", "exec", ns, "nft", "add", "table", "inet", "dqn",
                ],
                vec![
                    "ip",
                    "netns",
                    "exec",
                    ns,
                    "nft",
                    "add",
                    "chain",
                    "inet",
                    "dqn",
                    "out",
                    "{ type filter hook output priority 0; }",
                ],
                vec![
                    "ip", "netns", "exec", ns, "nft", "add", "rule", "inet", "dqn", "out", "ip",
                    "daddr", peer, "numgen", "random", "mod", "1000", "<", &drop, "drop",
                ],
            ];
            for step in steps {
                if let Err(e) = sh(&step) {
                    panic!("degrading the link: {e}");
                }
            }
        }
    }

    /// Cuts (`up` false) or restores the actor host's side of the link.
    fn link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        if let Err(e) = sh(&["ip", "-n", &self.actor, "link", "set", "va", state]) {
            panic!("{e}");
        }
    }

    /// Starts workspace binary `name` with `args` on host `ns`, under its own mount
    /// namespace with fresh /dev/shm and /tmp/iceoryx2; its stderr is piped.
    fn start(&self, ns: &str, name: &str, args: &[&str]) -> KillOnDrop {
        let script = "mount -t tmpfs dqn /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs dqn /tmp/iceoryx2 && exec \"$@\"";
        KillOnDrop(
            Command::new("ip")
                .args([
                    "netns",
                    "exec",
                    ns,
                    "unshare",
                    "-m",
                    "--propagation",
                    "private",
                ])
                .args(["sh", "-c", script, "sh"])
                .arg(bin(name))
                .args(args)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap_or_else(|e| panic!("{name} starts in {ns}: {e}")),
        )
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for ns in [&self.learner, &self.actor] {
            if let Ok(out) = Command::new("ip").args(["netns", "pids", ns]).output() {
                for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
                    if let Ok(pid) = pid.parse::<i32>() {
                        // SAFETY: kill has no memory preconditions.
                        unsafe { libc::kill(pid, libc::SIGKILL) };
                    }
                }
            }
            let _ = sh(&["ip", "netns", "del", ns]);
        }
    }
}

fn learner_args<'a>(
    run: &'a str,
    dir: &'a str,
    endpoint: &'a str,
    secret: &'a str,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut all = vec![
        "train",
        "--run-secret-file",
        secret,
        "--run-id",
        run,
        "--out",
        dir,
        "--no-tensorboard",
        "--listen",
        endpoint,
        "--actors",
        "1",
        "--remote-actors",
        "1",
        "--max-env-steps",
        "100000000",
    ];
    all.extend(extra);
    all
}

fn actor_args<'a>(run: &'a str, endpoint: &'a str, secret: &'a str) -> Vec<&'a str> {
    vec![
        "--run-secret-file",
        secret,
        "--connect",
        endpoint,
        "--run",
        run,
        "--index",
        "1",
        "--connect-timeout",
        "60",
    ]
}

#[test]
#[ignore = "needs root, ip, tc, nft and unshare (scripts/test runs it where they are)"]
fn through_a_slow_lossy_link_no_transition_is_lost() {
    let _s = serial();
    require_prerequisites();
    let rate = std::env::var("DQN_NETNS_RATE").unwrap_or_else(|_| "50mbit".into());
    let permille: u32 = std::env::var("DQN_NETNS_LOSS_PERMILLE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let tmp = Scratch::new("netns-lossy");
    let creds = Credentials::make(&tmp.join("creds"));
    let secret = creds.file("run-secret");
    let dir = tmp.join("run");
    let run = unique_run_id("nslossy");
    let endpoint = format!("tcp/{LEARNER_ADDR}:7447");
    let hosts = Hosts::new("x");
    hosts.degrade(&rate, permille);
    let mut l = hosts.start(
        &hosts.learner,
        "learner",
        &learner_args(&run, &dir, &endpoint, &secret, &["--max-seconds", "8"]),
    );
    let mut a = hosts.start(&hosts.actor, "actor", &actor_args(&run, &endpoint, &secret));
    let status = wait_exit(&mut l, LONG);
    let err = integration_tests::stderr_of(&mut l);
    assert!(status.success(), "{err}");
    let actor_status = wait_exit(&mut a, LONG);
    let actor_err = integration_tests::stderr_of(&mut a);
    assert!(actor_status.success(), "{actor_err}");
    let m = metrics(&dir);
    let remote = actor_stats(&m, 1);
    assert_eq!(remote.len(), 1, "{remote:?}");
    let r = &remote[0];
    assert_eq!(r["transport"], "zenoh");
    assert!(r["batches_received"].as_u64().unwrap_or(0) > 0, "{r}");
    assert_eq!(r["batches_sent"], r["batches_received"], "{r}");
    assert_eq!(r["batches_dropped"], 0, "{r}");
    assert_eq!(r["finished"], true, "{r}");
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    let zenoh = m["transports"]
        .as_array()
        .and_then(|t| t.iter().find(|t| t["transport"] == "zenoh"))
        .expect("zenoh figures");
    eprintln!(
        "link {rate}, {permille}/1000 packets dropped each way: remote actor {:.0} env steps/s ({} batches, 0 lost); credit rtt p50 {:.0} us p99 {:.0} us; weights rtt p50 {:.0} us p99 {:.0} us; local actor {:.0} env steps/s",
        r["env_steps_per_second"].as_f64().unwrap_or(0.0),
        r["batches_received"],
        zenoh["credit_round_trip_us"]["p50"].as_f64().unwrap_or(0.0),
        zenoh["credit_round_trip_us"]["p99"].as_f64().unwrap_or(0.0),
        zenoh["weights_round_trip_us"]["p50"]
            .as_f64()
            .unwrap_or(0.0),
        zenoh["weights_round_trip_us"]["p99"]
            .as_f64()
            .unwrap_or(0.0),
        actor_stats(&m, 0)[0]["env_steps_per_second"]
            .as_f64()
            .unwrap_or(0.0),
    );
}

#[test]
#[ignore = "needs root, ip, tc, nft and unshare (scripts/test runs it where they are)"]
fn a_partition_past_the_lease_is_noticed_on_both_sides_and_the_actor_rejoins() {
    let _s = serial();
    require_prerequisites();
    let tmp = Scratch::new("netns-partition");
    let creds = Credentials::make(&tmp.join("creds"));
    let secret = creds.file("run-secret");
    let dir = tmp.join("run");
    let run = unique_run_id("nspart");
    let endpoint = format!("tcp/{LEARNER_ADDR}:7447");
    let hosts = Hosts::new("p");
    let mut l = hosts.start(
        &hosts.learner,
        "learner",
        &learner_args(&run, &dir, &endpoint, &secret, &["--max-seconds", "150"]),
    );
    let mut first = hosts.start(&hosts.actor, "actor", &actor_args(&run, &endpoint, &secret));
    wait_for_line(&mut first, "claimed slot 1", LONG);
    std::thread::sleep(Duration::from_millis(500));
    hosts.link(false);
    let cut = Instant::now();
    // Whichever comes first: its token gone by the Zenoh lease, or the learner's own
    // lease on an owner that holds credit and sends nothing.
    let gone = wait_for_line(&mut l, "learner: warning: actor 1 ", LONG);
    assert!(
        gone.contains("is gone") || gone.contains("past the learner's 1.0 s lease"),
        "{gone}"
    );
    let learner_noticed = cut.elapsed();
    let status = wait_exit(&mut first, LONG);
    let actor_noticed = cut.elapsed();
    eprintln!(
        "link cut: the learner freed the slot after {learner_noticed:?} ({gone}); the actor exited after {actor_noticed:?}"
    );
    assert_eq!(
        status.code(),
        Some(1),
        "the cut-off actor exits with an error"
    );
    hosts.link(true);
    let mut second = hosts.start(&hosts.actor, "actor", &actor_args(&run, &endpoint, &secret));
    wait_for_line(&mut second, "claimed slot 1", LONG);
    std::thread::sleep(Duration::from_millis(500));
    signal(l.0.id(), libc::SIGINT);
    assert_eq!(wait_exit(&mut l, LONG).code(), Some(130));
    assert!(wait_exit(&mut second, LONG).success());
    let m = metrics(&dir);
    let incarnations = actor_stats(&m, 1);
    assert_eq!(incarnations.len(), 2, "{incarnations:?}");
    let how = incarnations[0]["crashed"]
        .as_str()
        .expect("the cut-off one is lost");
    assert!(
        how.contains("liveliness token disappeared") || how.contains("lease"),
        "{how}"
    );
    assert_eq!(incarnations[0]["batches_dropped"], 0);
    assert_eq!(incarnations[1]["finished"], true, "{}", incarnations[1]);
    assert_eq!(
        incarnations[1]["batches_sent"],
        incarnations[1]["batches_received"]
    );
    assert_eq!(
        actor_stats(&m, 0)[0]["finished"],
        true,
        "the local actor went on"
    );
}
