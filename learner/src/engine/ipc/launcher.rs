//! Spawning actor processes and making sure none outlives the learner.

use crate::rundir::IoError;
use dqn_rollout::launch::ActorArgs;
use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Why actor processes could not be started or kept.
#[derive(Debug, thiserror::Error)]
pub enum ActorsError {
    /// There is no actor binary where it was looked for.
    #[error("actor binary {} not found", .0.display())]
    BinaryNotFound(PathBuf),
    /// This executable's own path is unknown, so the actor beside it cannot be found.
    #[error("cannot locate this executable to find the actor binary beside it: {0}")]
    NoSelf(#[source] std::io::Error),
    /// The binary could not be started.
    #[error("cannot start {}: {source}", bin.display())]
    Spawn {
        /// The binary.
        bin: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The actor's log file could not be created.
    #[error(transparent)]
    Log(#[from] IoError),
    /// The actor binary is there but cannot be run.
    #[error("actor binary {} is not executable (chmod +x it, or pass another --actor-bin)", .0.display())]
    NotExecutable(PathBuf),
    /// An actor died of a bus error: the shared memory it maps is not there, which a
    /// respawn would only meet again.
    #[error(
        "actor {index} died of SIGBUS (a bus error): the shared memory it writes could not be backed, most likely because /dev/shm is full (see `df -h /dev/shm`); not respawned"
    )]
    BusError {
        /// Its slot.
        index: usize,
    },
    /// Every spawned actor is gone and no data arrives.
    #[error(
        "all {actors} spawned actors exited and no data arrived for {secs} s after {env_steps} env steps; see actor-*.log in the run directory"
    )]
    AllGone {
        /// Actors spawned.
        actors: usize,
        /// Seconds without data.
        secs: f64,
        /// Env steps stored.
        env_steps: u64,
    },
    /// Fewer actors than `--wait-for-actors` asked for claimed a slot in time.
    #[error(
        "only {joined} of the {wanted} actors --wait-for-actors asks for claimed a slot within {secs} s (--wait-timeout); see the learner's run id line for how they join"
    )]
    NotJoined {
        /// Actors that held a slot when the wait ended.
        joined: usize,
        /// Actors waited for.
        wanted: usize,
        /// Seconds waited.
        secs: f64,
    },
}

impl ActorsError {
    /// True when the user can fix it (a missing or unrunnable binary).
    pub fn is_usage(&self) -> bool {
        matches!(self, Self::BinaryNotFound(_) | Self::NotExecutable(_))
    }
}

/// The actor binary: `given`, else `actor` next to this executable.
pub fn actor_binary(given: Option<&Path>) -> Result<PathBuf, ActorsError> {
    let path = match given {
        Some(p) => p.to_path_buf(),
        None => std::env::current_exe()
            .map_err(ActorsError::NoSelf)?
            .with_file_name("actor"),
    };
    if !path.is_file() {
        return Err(ActorsError::BinaryNotFound(path));
    }
    let runnable = std::ffi::CString::new(path.as_os_str().as_encoded_bytes())
        // SAFETY: a valid NUL-terminated path.
        .is_ok_and(|c| unsafe { libc::access(c.as_ptr(), libc::X_OK) } == 0);
    let any_x = std::fs::metadata(&path).is_ok_and(|m| {
        use std::os::unix::fs::PermissionsExt;
        m.permissions().mode() & 0o111 != 0
    });
    if runnable && any_x {
        Ok(path)
    } else {
        Err(ActorsError::NotExecutable(path))
    }
}

/// One spawned actor process.
#[derive(Debug)]
struct Spawned {
    index: usize,
    generation: u32,
    child: Child,
}

/// An actor process that ended before it was told to stop.
#[derive(Debug, Clone, PartialEq)]
pub struct Exited {
    /// Its slot.
    pub index: usize,
    /// Its incarnation.
    pub generation: u32,
    /// How it ended, e.g. "killed by signal 9 (SIGKILL)".
    pub how: String,
    /// The signal that ended it, if one did.
    pub signal: Option<i32>,
}

/// How a process ended, in words.
fn describe(status: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig} ({})", signal_name(sig)),
        (None, None) => format!("ended ({status})"),
    }
}

/// The name of signal `sig` ("SIGBUS").
fn signal_name(sig: i32) -> String {
    // SAFETY: strsignal returns a pointer to a static or thread-local string (or NULL),
    // read at once.
    let text = unsafe {
        let p = libc::strsignal(sig);
        (!p.is_null()).then(|| std::ffi::CStr::from_ptr(p).to_string_lossy().into_owned())
    };
    let abbrev = match sig {
        libc::SIGBUS => "SIGBUS",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGABRT => "SIGABRT",
        libc::SIGINT => "SIGINT",
        libc::SIGILL => "SIGILL",
        libc::SIGFPE => "SIGFPE",
        _ => return text.unwrap_or_else(|| format!("signal {sig}")),
    };
    abbrev.to_string()
}

/// The state letter of process `pid` in `/proc/<pid>/stat` (R, S, T, Z, ...).
fn process_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = &stat[stat.rfind(')')? + 1..];
    after.split_whitespace().next()?.chars().next()
}

/// Opens an actor's log for appending: a log already there (a second resume from the
/// same checkpoint starts the same generation again) is kept, and the new process's lines
/// follow a marker.
fn open_log(log: &Path, generation: u32) -> Result<File, IoError> {
    use std::io::Write;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(IoError::at("opening the actor log", log))?;
    let earlier = file
        .metadata()
        .map_err(IoError::at("opening the actor log", log))?
        .len();
    if earlier > 0 {
        writeln!(
            file,
            "==== a later learner (pid {}) started generation {generation} of this slot; its lines follow ====",
            std::process::id()
        )
        .map_err(IoError::at("writing the actor log", log))?;
    }
    Ok(file)
}

/// Spawned actors, killed on drop if still running.
#[derive(Debug, Default)]
pub struct Actors {
    children: Vec<Spawned>,
}

impl Actors {
    /// Spawns the actor `args` describes from `bin`, its stderr going to `log`. The
    /// kernel sends the actor SIGTERM if the learner dies first.
    pub fn spawn(&mut self, bin: &Path, args: &ActorArgs, log: &Path) -> Result<(), ActorsError> {
        let stderr = open_log(log, args.generation)?;
        let parent = std::process::id();
        let mut command = Command::new(bin);
        command
            .args(args.to_args())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            // Its own process group: a terminal's Ctrl-C reaches only the learner, which
            // then stops its actors in order.
            .process_group(0);
        // SAFETY: between fork and exec the closure only makes async-signal-safe calls
        // (prctl, getppid, _exit) and touches no memory of the parent.
        unsafe {
            command.pre_exec(move || {
                // Stop (cleanly: the actor handles SIGTERM) when the learner dies; the
                // thread that spawns actors is the learner's main thread, which lives as
                // long as the run. Do not start at all if the learner already died.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                if libc::getppid() as u32 != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = command.spawn().map_err(|source| ActorsError::Spawn {
            bin: bin.to_path_buf(),
            source,
        })?;
        self.children.push(Spawned {
            index: args.index as usize,
            generation: args.generation,
            child,
        });
        Ok(())
    }

    /// True while incarnation `generation` of actor `index` is one of the spawned ones.
    pub fn has(&self, index: usize, generation: u32) -> bool {
        self.children
            .iter()
            .any(|s| s.index == index && s.generation == generation)
    }

    /// Kills incarnation `generation` of actor `index` (a stalled one); the next
    /// [`Self::reap`] reports it.
    pub fn kill(&mut self, index: usize, generation: u32) {
        for s in &mut self.children {
            if s.index == index && s.generation == generation {
                let _ = s.child.kill();
            }
        }
    }

    /// Number of spawned actors still running.
    pub fn running(&mut self) -> usize {
        self.children
            .iter_mut()
            .map(|s| usize::from(matches!(s.child.try_wait(), Ok(None))))
            .sum()
    }

    /// The actors that have exited since the last call (while the run goes on, every
    /// exit is a crash), removed from the set.
    pub fn reap(&mut self) -> Vec<Exited> {
        let mut gone = Vec::new();
        self.children.retain_mut(|s| {
            let (how, signal) = match s.child.try_wait() {
                Ok(None) => return true,
                Ok(Some(status)) => {
                    use std::os::unix::process::ExitStatusExt;
                    (describe(status), status.signal())
                }
                Err(e) => (format!("lost ({e})"), None),
            };
            gone.push(Exited {
                index: s.index,
                generation: s.generation,
                how,
                signal,
            });
            false
        });
        gone
    }

    /// Waits up to `timeout` for every actor to exit, then kills the rest. Returns what
    /// went wrong: actors that had to be killed or exited with an error.
    pub fn finish(&mut self, timeout: Duration, mut while_waiting: impl FnMut()) -> Vec<String> {
        // A stopped process (SIGSTOP) cannot answer the stop order: kill it at once.
        for s in &mut self.children {
            if process_state(s.child.id()) == Some('T') {
                let _ = s.child.kill();
            }
        }
        let start = Instant::now();
        while self.running() > 0 && start.elapsed() < timeout {
            while_waiting();
            std::thread::sleep(Duration::from_millis(2));
        }
        let mut problems = Vec::new();
        for Spawned { index, child, .. } in &mut self.children {
            match child.try_wait() {
                Ok(Some(status)) if status.success() => {}
                Ok(Some(status)) => {
                    problems.push(format!("actor {index} {}", describe(status)));
                }
                _ => {
                    let _ = child.kill();
                    let _ = child.wait();
                    problems.push(format!("actor {index} did not stop and was killed"));
                }
            }
        }
        self.children.clear();
        problems
    }
}

impl Drop for Actors {
    fn drop(&mut self) {
        for s in &mut self.children {
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
    }
}
