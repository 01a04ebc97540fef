//! Whether a peer process on this host still runs.

use std::cell::Cell;
use std::time::{Duration, Instant};

/// True while process `pid` is running. A zombie (dead but not yet reaped by its parent)
/// counts as dead: a crashed learner can stay a zombie for a long time.
pub fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the parenthesised command name, which may itself contain ')'.
        Ok(stat) => match stat
            .rfind(')')
            .and_then(|i| stat[i + 1..].split_whitespace().next())
        {
            Some("Z" | "X" | "x") => false,
            Some(_) => true,
            None => false,
        },
        Err(_) => false,
    }
}

/// How long an actor trusts a look at the learner's process before it looks again.
pub const LOOK_EVERY: Duration = Duration::from_millis(10);

/// [`process_alive`] for a peer asked about before every batch, looked up at most once
/// per period: a look reads `/proc`, which before every batch took a large share of a fast
/// actor's time. A death is still seen within a period of
/// the next question; a dead answer is kept, since a process never comes back.
///
/// A peer that was this process's parent when the watch was made is gone as soon as it
/// no longer is (a cheap `getppid`, asked every time): a dying parent hands its children
/// to another process, and sends a spawned actor its parent-death signal, before `/proc`
/// shows it as a zombie, so a look at `/proc` right after that signal can still see it
/// running.
#[derive(Debug)]
pub struct ProcessWatch {
    period: Duration,
    /// This process's parent when the watch was made.
    parent: u32,
    /// The pid last looked at, when, and what was seen.
    last: Cell<Option<(u32, Instant, bool)>>,
}

impl ProcessWatch {
    /// A watch that looks again once `period` has passed since its last look.
    pub fn new(period: Duration) -> Self {
        Self {
            period,
            parent: std::os::unix::process::parent_id(),
            last: Cell::new(None),
        }
    }

    /// True while process `pid` is running, as of a look at most a period old.
    pub fn alive(&self, pid: u32) -> bool {
        if self.left_us(pid) {
            return false;
        }
        let now = Instant::now();
        if let Some((seen, at, alive)) = self.last.get()
            && seen == pid
            && (!alive || now.duration_since(at) < self.period)
        {
            return alive;
        }
        self.look(pid, now)
    }

    /// True while process `pid` is running, looking now.
    pub fn alive_now(&self, pid: u32) -> bool {
        !self.left_us(pid) && self.look(pid, Instant::now())
    }

    /// True when `pid` was this process's parent and no longer is.
    fn left_us(&self, pid: u32) -> bool {
        pid == self.parent && std::os::unix::process::parent_id() != pid
    }

    fn look(&self, pid: u32, now: Instant) -> bool {
        let alive = process_alive(pid);
        self.last.set(Some((pid, now, alive)));
        alive
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reaped_child() -> u32 {
        let mut child = std::process::Command::new("true")
            .spawn()
            .expect("spawn true");
        let pid = child.id();
        child.wait().expect("reap");
        pid
    }

    #[test]
    fn a_watch_looks_again_only_once_its_period_passed() {
        let me = std::process::id();
        let dead = reaped_child();
        let always = ProcessWatch::new(Duration::ZERO);
        assert!(always.alive(me));
        assert!(!always.alive(dead));
        // A long period keeps the first answer for the same pid: the cost it saves.
        let lazy = ProcessWatch::new(Duration::from_secs(3600));
        assert!(lazy.alive(me));
        assert!(!lazy.alive(dead), "another pid is looked up");
        assert!(!lazy.alive(dead), "a dead answer is kept");
        assert!(lazy.alive(me), "going back to a pid looks again");
        assert!(!lazy.alive_now(dead));
        // This test's parent (cargo's runner or a shell) is still its parent.
        let parent = std::os::unix::process::parent_id();
        assert!(lazy.alive(parent) && lazy.alive_now(parent));
    }

    #[test]
    fn this_process_is_alive_and_a_reaped_child_is_not() {
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(reaped_child()));
    }

    #[test]
    fn an_unreaped_child_counts_as_dead() {
        let mut child = std::process::Command::new("true")
            .spawn()
            .expect("spawn true");
        let pid = child.id();
        let start = std::time::Instant::now();
        // `true` exits at once; until reaped it is a zombie, which is not alive.
        while process_alive(pid) {
            assert!(
                start.elapsed() < std::time::Duration::from_secs(10),
                "zombie seen as alive"
            );
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        child.wait().expect("reap");
    }
}
