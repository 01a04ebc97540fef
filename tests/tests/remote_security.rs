//! Remote actors only by invitation, with the real binaries on loopback: over QUIC (TLS
//! 1.3) with certificates of the run's CA both ways a remote actor joins and the run
//! solves,
//! losing nothing; and each way in without an invitation is refused, with a clear
//! message on the actor's side, a counter on the learner's, and nothing stored: no
//! certificate, a certificate of another CA, a valid certificate with the wrong run
//! secret, a claim of someone else's slot, a peer flooding batches past its credit, an
//! oversized message.

use dqn_env::EnvId;
use dqn_nn::NetShape;
use dqn_wire::remote::{RunSecret, codec};
use dqn_wire::{ASSIGN_GENERATION, BatchHeader, Kind, LAYOUT_VERSION, node_words};
use dqn_wire::{RecordLayout, Records, Transition};
use integration_tests::{
    Credentials, KillOnDrop, Scratch, actor_stats, free_endpoint, metrics, serial, signal, spawn,
    stderr_of, u, unique_run_id, wait_exit,
};
use std::time::{Duration, Instant};
use zenoh::Wait;

const LONG: Duration = Duration::from_secs(180);

/// A learner of run `run` into `dir`, listening over TLS with `creds`, with `args`.
fn tls_learner(
    run: &str,
    dir: &str,
    endpoint: &str,
    creds: &Credentials,
    args: &[&str],
) -> KillOnDrop {
    let mut all: Vec<String> = [
        "train",
        "--run-id",
        run,
        "--out",
        dir,
        "--no-tensorboard",
        "--listen",
        endpoint,
    ]
    .map(String::from)
    .to_vec();
    all.extend(creds.tls_args("learner"));
    all.extend(creds.secret_args());
    all.extend(args.iter().map(|a| a.to_string()));
    spawn(
        "learner",
        &all.iter().map(String::as_str).collect::<Vec<_>>(),
    )
}

/// The arguments of an actor of run `run` at slot `index` reaching `endpoint` with
/// `tls` (the TLS flags) and the run secret in `secret`, waiting `timeout` seconds for
/// the learner.
fn actor_args(
    run: &str,
    endpoint: &str,
    index: u32,
    tls: &[String],
    secret: &str,
    timeout: &str,
) -> Vec<String> {
    let mut all: Vec<String> = [
        "--connect",
        endpoint,
        "--run",
        run,
        "--index",
        &index.to_string(),
        "--connect-timeout",
        timeout,
        "--run-secret-file",
        secret,
    ]
    .map(String::from)
    .to_vec();
    all.extend(tls.iter().cloned());
    all
}

/// Runs an actor that must be refused: exit code 1 and `needle` in what it says.
#[track_caller]
fn refused(args: &[String], needle: &str) -> String {
    let out = std::process::Command::new(integration_tests::bin("actor"))
        .args(args)
        .output()
        .expect("actor starts");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    err
}

/// A raw Zenoh client at `endpoint` with the CA of `creds` and, if `cert` names a side,
/// that side's certificate.
fn raw_session(
    endpoint: &str,
    creds: &Credentials,
    cert: Option<&str>,
) -> zenoh::Result<zenoh::Session> {
    let mut config = zenoh::Config::default();
    let quoted = |s: String| format!("\"{s}\"");
    let mut settings = vec![
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".into()),
        (
            "transport/link/tls/root_ca_certificate",
            quoted(creds.file("ca.pem")),
        ),
    ];
    match cert {
        Some(side) => {
            settings.push(("transport/link/tls/enable_mtls", "true".into()));
            settings.push((
                "transport/link/tls/connect_certificate",
                quoted(creds.file(&format!("{side}.pem"))),
            ));
            settings.push((
                "transport/link/tls/connect_private_key",
                quoted(creds.file(&format!("{side}-key.pem"))),
            ));
        }
        None => settings.push(("transport/link/tls/enable_mtls", "false".into())),
    }
    for (k, v) in settings {
        config.insert_json5(k, &v).expect("config");
    }
    zenoh::open(config).wait()
}

#[test]
fn over_tls_a_remote_actor_joins_and_the_run_solves_losing_nothing() {
    let _s = serial();
    let tmp = Scratch::new("tls-solve");
    let creds = Credentials::make(&tmp.join("creds"));
    let dir = tmp.join("run");
    let run = unique_run_id("tsolve");
    let endpoint = free_endpoint("quic");
    let secret = creds.file("run-secret");
    let mut actor = spawn(
        "actor",
        &actor_args(&run, &endpoint, 0, &creds.tls_args("actor"), &secret, "60")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let mut l = tls_learner(
        &run,
        &dir,
        &endpoint,
        &creds,
        &[
            "--actors",
            "0",
            "--remote-actors",
            "1",
            "--until-solved",
            "--max-env-steps",
            "400000",
        ],
    );
    let status = wait_exit(&mut l, LONG);
    let err = stderr_of(&mut l);
    assert!(status.success(), "{err}");
    assert!(!err.contains("warning"), "TLS draws no warning: {err}");
    let a = wait_exit(&mut actor, LONG);
    let actor_err = stderr_of(&mut actor);
    assert!(a.success(), "{actor_err}");
    assert!(actor_err.contains("claimed slot 0"), "{actor_err}");
    let m = metrics(&dir);
    assert_eq!(m["solved"], true, "{m}");
    let remote = &actor_stats(&m, 0)[0];
    assert_eq!(remote["transport"], "zenoh");
    assert!(u(&remote["batches_received"]) > 0, "{remote}");
    assert_eq!(
        remote["batches_sent"], remote["batches_received"],
        "{remote}"
    );
    assert_eq!(remote["batches_dropped"], 0);
    assert_eq!(remote["finished"], true, "its last message came: {remote}");
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    let r = &m["remote_refused"];
    assert_eq!(r["tls_handshakes"], 0, "{r}");
    assert_eq!(r["unauthenticated"], 0, "{r}");
}

#[test]
fn peers_without_an_invitation_are_refused_counted_and_store_nothing() {
    let _s = serial();
    let tmp = Scratch::new("tls-refuse");
    let creds = Credentials::make(&tmp.join("creds"));
    let other = Credentials::make(&tmp.join("other"));
    let dir = tmp.join("run");
    let run = unique_run_id("trefuse");
    let endpoint = free_endpoint("quic");
    let secret = creds.file("run-secret");
    let tls = creds.tls_args("actor");
    let mut l = tls_learner(
        &run,
        &dir,
        &endpoint,
        &creds,
        &[
            "--actors",
            "0",
            "--remote-actors",
            "3",
            "--max-env-steps",
            "100000000",
            "--max-seconds",
            "150",
        ],
    );
    let mut good = spawn(
        "actor",
        &actor_args(&run, &endpoint, 0, &tls, &secret, "60")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    std::thread::sleep(Duration::from_secs(3));

    // No certificate: plain TCP where the learner takes QUIC only, a QUIC client that
    // shows none, and an actor told TLS without its certificate.
    let plain = endpoint.replace("quic/", "tcp/");
    refused(
        &actor_args(&run, &plain, 1, &[], &secret, "5"),
        "refuses tcp/",
    );
    assert!(
        raw_session(&endpoint, &creds, None).is_err(),
        "a client without a certificate gets no session"
    );
    let out = std::process::Command::new(integration_tests::bin("actor"))
        .args(actor_args(&run, &endpoint, 1, &[], &secret, "5"))
        .output()
        .expect("actor starts");
    assert_eq!(
        out.status.code(),
        Some(2),
        "a quic/ endpoint needs the TLS flags"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("--tls-cert"));
    // A certificate of another CA (this actor trusts the learner's CA).
    let mut foreign = creds.tls_args("actor");
    foreign[3] = other.file("actor.pem");
    foreign[5] = other.file("actor-key.pem");
    refused(
        &actor_args(&run, &endpoint, 1, &foreign, &secret, "5"),
        "nothing answers",
    );
    // A valid certificate, another run's secret.
    refused(
        &actor_args(&run, &endpoint, 2, &tls, &other.file("run-secret"), "5"),
        "run secret",
    );
    // Someone else's slot.
    refused(
        &actor_args(&run, &endpoint, 0, &tls, &secret, "5"),
        "another live actor owns it",
    );

    // A peer with certificate and secret that floods batches past its credit, and sends
    // messages larger than any batch of the run.
    let session = raw_session(&endpoint, &creds, Some("actor")).expect("a session");
    let run_secret = RunSecret::read(secret.as_ref()).expect("the run secret");
    let publisher = session
        .declare_publisher(format!("dqn/{run}/batches/1"))
        // As a real actor's: Zenoh holds the sender back rather than dropping its
        // messages, so that every one reaches the learner's checks.
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .expect("publisher");
    let spec = EnvId::CartPole.spec();
    let num_params = NetShape::for_env(spec, &[128, 128])
        .expect("shape")
        .num_params();
    let node = node_words(0xf100d);
    let layout = RecordLayout::of_env(EnvId::CartPole).expect("fits");
    let steps = |n| {
        let mut r = Records::with_capacity(layout, n);
        (0..n).for_each(|_| r.push_transition(&Transition::default()));
        r
    };
    let put = |header: &BatchHeader, records: &Records, seal: bool| {
        let mut bytes = codec::encode_batch(header, records.as_slice());
        if seal {
            run_secret.seal(&mut bytes);
        }
        publisher.put(bytes).wait().expect("put");
    };
    let claim = BatchHeader {
        layout: LAYOUT_VERSION,
        kind: Kind::Claim as u32,
        actor: 1,
        generation: ASSIGN_GENERATION,
        node,
        batch_size: 64,
        num_params: num_params as u64,
        env: EnvId::CartPole.code(),
        obs_dim: spec.obs_dim as u32,
        num_actions: spec.num_actions as u32,
        ..BatchHeader::default()
    };
    let credits = session
        .declare_subscriber(format!("dqn/{run}/credits"))
        .wait()
        .expect("credits subscriber");
    // As a real actor does: nothing is sent before the learner's subscriber is known
    // (a put before that goes nowhere).
    let matched = Instant::now();
    while !publisher
        .matching_status()
        .wait()
        .is_ok_and(|m| m.matching())
    {
        assert!(
            matched.elapsed() < Duration::from_secs(60),
            "the learner never subscribed to slot 1's batches"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    put(&claim, &steps(0), true);
    // The generation the learner gave the claim, and its first credit, from its credits.
    let (generation, first_grant) = loop {
        let sample = credits
            .recv_timeout(Duration::from_secs(30))
            .expect("credits")
            .expect("credits before the timeout");
        let c = codec::decode_credits(&sample.payload().to_bytes()).expect("credits decode");
        let slot = c.slots[1];
        if slot.owner == node && slot.granted > 0 {
            break (slot.generation, slot.granted);
        }
    };
    let batch = steps(64);
    let data = |seq: u64| BatchHeader {
        layout: LAYOUT_VERSION,
        kind: Kind::Data as u32,
        actor: 1,
        generation,
        node,
        seq,
        count: 64,
        env_steps: 64 * (seq + 1),
        ..claim
    };
    // Batch 0 within credit; once the learner took it (its grant moved on), batch 0 again,
    // as a replay of a captured message would be, into an empty queue.
    put(&data(0), &batch, true);
    let taken = Instant::now();
    loop {
        assert!(
            taken.elapsed() < Duration::from_secs(90),
            "the learner never took batch 0"
        );
        if let Ok(Some(sample)) = credits.recv_timeout(Duration::from_millis(100)) {
            let c = codec::decode_credits(&sample.payload().to_bytes()).expect("credits");
            if c.slots[1].granted > first_grant {
                break;
            }
        }
    }
    put(&data(0), &batch, true);
    // Then a flood far past the credit.
    const FLOOD: u64 = 300;
    for seq in 1..=FLOOD {
        put(&data(seq), &batch, true);
    }
    let big = BatchHeader {
        kind: Kind::Data as u32,
        generation,
        count: 65,
        seq: FLOOD + 1,
        ..claim
    };
    put(&big, &steps(65), true);
    put(&big, &steps(4096), false);
    std::thread::sleep(Duration::from_millis(500));
    drop(publisher);
    drop(credits);
    session.close().wait().expect("close");

    std::thread::sleep(Duration::from_millis(500));
    signal(l.0.id(), libc::SIGINT);
    assert_eq!(wait_exit(&mut l, LONG).code(), Some(130));
    let learner_err = stderr_of(&mut l);
    assert!(
        wait_exit(&mut good, LONG).success(),
        "{}",
        stderr_of(&mut good)
    );
    assert!(
        learner_err.contains("without the run secret's tag"),
        "{learner_err}"
    );
    let m = metrics(&dir);
    let r = &m["remote_refused"];
    assert!(
        u(&r["tls_handshakes"]) >= 2,
        "no certificate, another CA: {r}"
    );
    eprintln!("refused by the learner: {r}");
    assert!(r["first_tls_refusal"].is_string(), "{r}");
    assert!(u(&r["unauthenticated"]) >= 1, "the wrong secret: {r}");
    assert!(u(&r["oversized"]) >= 2, "{r}");
    assert!(u(&m["claims_refused"]) >= 2, "secret and taken: {m}");
    assert!(
        actor_stats(&m, 2).is_empty(),
        "the wrong secret got no slot"
    );
    // Every batch sent is accounted for: stored within its credit, refused, or a replay.
    let flooder = actor_stats(&m, 1);
    assert_eq!(flooder.len(), 1, "{flooder:?}");
    let accepted = u(&flooder[0]["batches_received"]);
    let refused_batches = u(&r["flooded"]) + u(&r["overflowed"]) + u(&m["batches_over_credit"]);
    assert_eq!(
        accepted + refused_batches + u(&m["batches_replayed"]),
        FLOOD + 2,
        "{r} {}",
        flooder[0]
    );
    assert_eq!(
        m["batches_replayed"], 1,
        "batch 0 sent again is not stored twice"
    );
    assert!(
        refused_batches > FLOOD / 2,
        "most went past its credit: {r}"
    );
    assert_eq!(
        u(&flooder[0]["transitions_stored"]),
        64 * accepted,
        "only batches within credit are stored"
    );
    // The invited actor lost nothing meanwhile.
    let g = &actor_stats(&m, 0)[0];
    assert_eq!(g["batches_sent"], g["batches_received"], "{g}");
    assert_eq!(g["batches_dropped"], 0, "{g}");
    assert_eq!(g["finished"], true, "{g}");
}
