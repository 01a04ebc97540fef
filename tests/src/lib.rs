//! Helpers for the integration tests in `tests/`: finding the workspace's binaries and
//! scratch directories that clean up after themselves.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Duration;

/// Holds the tests of one test binary that start ipc runs or look at /dev/shm apart: each
/// takes this guard first (a test that panicked does not poison it for the others).
pub fn serial() -> MutexGuard<'static, ()> {
    static SERIAL: Mutex<()> = Mutex::new(());
    SERIAL.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A metrics count; the test fails naming the value when it is none.
pub fn u(v: &serde_json::Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("a count, not {v}"))
}

/// A loopback endpoint of Zenoh `scheme` (`tcp` or `quic`) on a port nobody listens on
/// now.
pub fn free_endpoint(scheme: &str) -> String {
    let port = if scheme == "quic" {
        let probe = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind a free UDP port");
        probe.local_addr().expect("its address").port()
    } else {
        let probe = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a free port");
        probe.local_addr().expect("its address").port()
    };
    format!("{scheme}/127.0.0.1:{port}")
}

/// Path of the workspace binary `name`, built by the same `cargo test` run (it sits next
/// to the test executable's `deps/` directory). `DQN_BIN_DIR` overrides the directory.
pub fn bin(name: &str) -> PathBuf {
    let dir = match std::env::var_os("DQN_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => {
            let exe = std::env::current_exe().expect("test executable path");
            exe.parent()
                .and_then(Path::parent)
                .expect("test executable lives in target/<profile>/deps")
                .to_path_buf()
        }
    };
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "binary {} not found; `cargo test --workspace` builds it (through the integration tests of its own package)",
        path.display()
    );
    path
}

/// The repository's root (the parent of this crate).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate sits in the repository")
        .to_path_buf()
}

/// The Python the tests run: `var` when it is set, else the test venv that `scripts/test`
/// makes (`target/test-venv`: the actor package from `python/`, and the pinned packages of
/// `tests/python/requirements.txt`). Without either the test fails, saying how to make it.
pub fn python(var: &str) -> PathBuf {
    if let Some(p) = std::env::var_os(var) {
        return PathBuf::from(p);
    }
    let venv = repo().join("target/test-venv/bin/python");
    assert!(
        venv.is_file(),
        "no test venv at {}: `scripts/test` makes it (and runs the whole suite), or set {var} to a Python with the packages of tests/python/requirements.txt",
        venv.display()
    );
    venv
}

/// Runs `learner` with `args` and returns its output.
pub fn learner(args: &[&str]) -> Output {
    Command::new(bin("learner"))
        .args(args)
        .output()
        .expect("learner binary starts")
}

/// Fails the test with the process's stderr unless it exited with status 0.
#[track_caller]
pub fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The rows of `dir/episodes.csv` without the wall-clock column: what must be identical
/// between two runs of the same seed.
pub fn episodes_without_wall(dir: &str) -> Vec<String> {
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let wall = header
        .iter()
        .position(|c| *c == "wall_seconds")
        .expect("wall_seconds column");
    text.lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(wall);
            f.join(",")
        })
        .collect()
}

/// `dir/metrics.json`, parsed.
pub fn metrics(dir: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(format!("{dir}/metrics.json")).expect("metrics.json");
    serde_json::from_str(&text).expect("metrics.json is valid JSON")
}

/// The entries of `metrics.json`'s `actors` for slot `index`: its incarnations, in order.
pub fn actor_stats(m: &serde_json::Value, index: u64) -> Vec<serde_json::Value> {
    m["actors"]
        .as_array()
        .expect("actors")
        .iter()
        .filter(|a| a["index"] == index)
        .cloned()
        .collect()
}

/// A child process killed (with its process group) if the test ends before it does.
#[derive(Debug)]
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Sends SIGINT to `pid`, as Ctrl-C in a terminal would.
pub fn interrupt(pid: u32) {
    signal(pid, libc::SIGINT);
}

/// Sends signal `sig` to `pid`.
pub fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) with a pid we spawned and a valid signal number.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

/// Files in /dev/shm now that were not in `before`: what a run left behind.
pub fn new_shm_files(before: &std::collections::BTreeSet<String>) -> Vec<String> {
    shm_files().difference(before).cloned().collect()
}

/// Names of the files in /dev/shm (where iceoryx2 keeps its shared memory).
pub fn shm_files() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// Actor processes of run `run` (command line containing `--run <run>`).
pub fn actors_of(run: &str) -> Vec<u32> {
    let needle = format!("--run\0{run}\0");
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()))
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains(&needle))
                .unwrap_or(false)
        })
        .filter(|pid| *pid != std::process::id())
        .collect()
}

/// The actor process of run `run` in slot `index`, if one is running.
pub fn actor_of(run: &str, index: u32) -> Option<u32> {
    let needle = format!("--index\0{index}\0");
    actors_of(run).into_iter().find(|pid| {
        std::fs::read(format!("/proc/{pid}/cmdline"))
            .map(|c| String::from_utf8_lossy(&c).contains(&needle))
            .unwrap_or(false)
    })
}

/// A run id unique to this test process and call.
pub fn unique_run_id(tag: &str) -> String {
    static COUNTER: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    format!("t-{tag}-{}-{n}", std::process::id())
}

/// A fresh directory under the system temp dir, removed on drop.
#[derive(Debug)]
pub struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// A new empty directory whose name starts with `tag`.
    pub fn new(tag: &str) -> Self {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let path = std::env::temp_dir().join(format!("dqn-{tag}-{}-{stamp}", std::process::id()));
        std::fs::create_dir_all(&path).expect("create scratch dir");
        Self { path }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A path inside the directory, as a string for command lines.
    pub fn join(&self, name: &str) -> String {
        self.path.join(name).to_string_lossy().into_owned()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Starts workspace binary `name` with `args`; its stdout is dropped, its stderr kept for
/// [`stderr_of`].
pub fn spawn(name: &str, args: &[&str]) -> KillOnDrop {
    KillOnDrop(
        Command::new(bin(name))
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{name} starts: {e}")),
    )
}

/// Waits until `dir/episodes.csv` has `rows` data rows, while `child` runs; fails after
/// `limit`.
pub fn wait_for_episodes(child: &mut KillOnDrop, dir: &str, rows: usize, limit: Duration) {
    let start = std::time::Instant::now();
    let path = format!("{dir}/episodes.csv");
    while std::fs::read_to_string(&path).map_or(0, |t| t.lines().count().saturating_sub(1)) < rows {
        assert!(start.elapsed() < limit, "{rows} episodes never came");
        assert!(
            matches!(child.0.try_wait(), Ok(None)),
            "the learner exited early: {}",
            stderr_of(child)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits for `child` to exit, failing after `limit` (a hang fails instead of hanging).
pub fn wait_exit(child: &mut KillOnDrop, limit: Duration) -> std::process::ExitStatus {
    let start = std::time::Instant::now();
    loop {
        if let Some(s) = child.0.try_wait().expect("wait") {
            return s;
        }
        assert!(start.elapsed() < limit, "did not exit within {limit:?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The child's stderr, once it has exited (or all of it written so far is read).
pub fn stderr_of(child: &mut KillOnDrop) -> String {
    let mut text = String::new();
    if let Some(mut e) = child.0.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut text);
    }
    text
}

/// Reads `child`'s stderr line by line until a line contains `needle` (returned), failing
/// after `limit` or when the stream ends.
pub fn wait_for_line(child: &mut KillOnDrop, needle: &str, limit: Duration) -> String {
    use std::io::BufRead;
    let stderr = child.0.stderr.take().expect("stderr is piped");
    let (tx, rx) = std::sync::mpsc::channel();
    let needle = needle.to_string();
    std::thread::spawn(move || {
        let mut seen = String::new();
        let mut found = false;
        // Read to the end, so that the child never writes into a closed pipe.
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if !found {
                seen.push_str(&line);
                seen.push('\n');
                if line.contains(&needle) {
                    found = true;
                    let _ = tx.send(Ok(line));
                }
            }
        }
        if !found {
            let _ = tx.send(Err(seen));
        }
    });
    match rx.recv_timeout(limit) {
        Ok(Ok(line)) => line,
        Ok(Err(seen)) => panic!("stderr ended without the line: {seen}"),
        Err(_) => panic!("no such line within {limit:?}"),
    }
}

/// Edits of a checkpoint file that keep its checksums valid, so that a test can reach the
/// checks behind them.
pub mod safetensors {
    use serde_json::Value;

    /// The JSON header and the data of a safetensors file.
    fn split(bytes: &[u8]) -> (Value, Vec<u8>) {
        let mut len = [0u8; 8];
        len.copy_from_slice(&bytes[..8]);
        let n = u64::from_le_bytes(len) as usize;
        let header = serde_json::from_slice(&bytes[8..8 + n]).expect("header JSON");
        (header, bytes[8 + n..].to_vec())
    }

    /// A safetensors file of `header` and `data`.
    fn join(header: &Value, data: &[u8]) -> Vec<u8> {
        let mut text = serde_json::to_vec(header).expect("header");
        while !text.len().is_multiple_of(8) {
            text.push(b' ');
        }
        let mut out = (text.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&text);
        out.extend_from_slice(data);
        out
    }

    fn crc(bytes: &[u8]) -> String {
        format!("{:08x}", crc32c::crc32c(bytes))
    }

    /// `bytes` with tensor `name`'s data changed by `edit` and its checksum updated.
    pub fn rewrite_tensor(bytes: &[u8], name: &str, edit: impl FnOnce(&mut [u8])) -> Vec<u8> {
        let (mut header, mut data) = split(bytes);
        let offsets = &header[name]["data_offsets"];
        let (a, b) = (
            offsets[0].as_u64().expect("start") as usize,
            offsets[1].as_u64().expect("end") as usize,
        );
        edit(&mut data[a..b]);
        let meta = &mut header["__metadata__"];
        let mut sums: serde_json::Map<String, Value> =
            serde_json::from_str(meta["tensor_crc32c"].as_str().expect("sums")).expect("JSON");
        sums.insert(name.into(), Value::String(crc(&data[a..b])));
        meta["tensor_crc32c"] = Value::String(serde_json::to_string(&sums).expect("sums"));
        join(&header, &data)
    }

    /// `bytes` with the metadata's state text changed by `edit` and its checksum updated.
    pub fn rewrite_state(bytes: &[u8], edit: impl FnOnce(&str) -> String) -> Vec<u8> {
        let (mut header, data) = split(bytes);
        let meta = &mut header["__metadata__"];
        let state = edit(meta["state"].as_str().expect("state"));
        meta["state_crc32c"] = Value::String(crc(state.as_bytes()));
        meta["state"] = Value::String(state);
        join(&header, &data)
    }
}

/// A CA, learner and actor certificates and a run secret made by `learner tls-certs`
/// in `dir`, for remote actors.
#[derive(Debug, Clone)]
pub struct Credentials {
    dir: String,
}

impl Credentials {
    /// Makes a set in `dir` (named by hosts `localhost` and `127.0.0.1`).
    pub fn make(dir: &str) -> Self {
        ok(&learner(&[
            "tls-certs",
            "--out",
            dir,
            "--hosts",
            "localhost,127.0.0.1",
        ]));
        Self { dir: dir.into() }
    }

    /// A file of the set.
    pub fn file(&self, name: &str) -> String {
        format!("{}/{name}", self.dir)
    }

    /// The run secret's flag, for learner and actors alike.
    pub fn secret_args(&self) -> Vec<String> {
        vec!["--run-secret-file".into(), self.file("run-secret")]
    }

    /// The TLS flags of `side` ("learner" or "actor") with this set's CA.
    pub fn tls_args(&self, side: &str) -> Vec<String> {
        vec![
            "--tls-ca".into(),
            self.file("ca.pem"),
            "--tls-cert".into(),
            self.file(&format!("{side}.pem")),
            "--tls-key".into(),
            self.file(&format!("{side}-key.pem")),
        ]
    }
}
