//! Cross-process latency of one transition batch over iceoryx2: ping-pong between this
//! process and a copy of itself, reporting one-way latency (half the round trip) with
//! hdrhistogram. Waiting is busy polling, sleeping on an iceoryx2 event, or sleeping on a
//! plain pipe (the kernel's wake-up alone, without iceoryx2, as a baseline for the event);
//! busy neighbour processes can be added to see what a loaded 2-core machine does.
//!
//! `cargo run --release -p dqn-benches --bin ipc_latency -- --wait event --neighbours 2`

use clap::{Parser, ValueEnum};
use dqn_wire::Transition;
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::io::{Read, Write};
use std::os::fd::{AsFd, AsRawFd, RawFd};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Wait {
    /// Spin on `receive()`.
    Busy,
    /// Sleep on an iceoryx2 event the sender notifies.
    Event,
    /// Sleep in `read` on a pipe the sender writes one byte to.
    Pipe,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Role {
    Ping,
    Pong,
    Spin,
}

#[derive(Debug, Parser)]
struct Args {
    /// How each side waits for the other's message.
    #[arg(long, value_enum, default_value_t = Wait::Event)]
    wait: Wait,
    /// Round trips to measure (after 1000 warm-up ones).
    #[arg(long, default_value_t = 20_000)]
    iterations: u64,
    /// Transitions per message.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Busy-spinning processes to run beside the two sides.
    #[arg(long, default_value_t = 0)]
    neighbours: usize,
    #[arg(long, value_enum, default_value_t = Role::Ping, hide = true)]
    role: Role,
    #[arg(long, default_value = "", hide = true)]
    id: String,
}

/// How a side learns that the peer sent.
enum Wake {
    Busy,
    /// Boxed: iceoryx2's ports are large and this is built once.
    Event(Box<(Notifier<ipc::Service>, Listener<ipc::Service>)>),
    /// One byte per message; the ping side holds the pong child's stdin and stdout.
    Pipe {
        tx: Box<dyn Write>,
        rx: Box<dyn Read>,
        rx_fd: RawFd,
    },
}

struct Side {
    out: Publisher<ipc::Service, [Transition], ()>,
    inp: Subscriber<ipc::Service, [Transition], ()>,
    wake: Wake,
    batch: usize,
    _node: Node<ipc::Service>,
}

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// A side's ends of the pipe pair: where it writes, where it reads, and the read end's fd.
type Pipe = (Box<dyn Write>, Box<dyn Read>, RawFd);

/// Waits until `fd` has data (or its writer closed it); false when `deadline` passed first.
fn readable_before(fd: RawFd, deadline: Instant) -> Res<bool> {
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(false);
        }
        let mut p = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = left.as_millis().clamp(1, 100) as libc::c_int;
        // SAFETY: `p` is one valid pollfd that lives across the call.
        let n = unsafe { libc::poll(&mut p, 1, ms) };
        if n > 0 {
            return Ok(true);
        }
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(e.into());
            }
        }
    }
}

impl Side {
    fn open(
        id: &str,
        me: &str,
        peer: &str,
        wait: Wait,
        batch: usize,
        pipe: Option<Pipe>,
    ) -> Res<Self> {
        // Ctrl-C ends the process at once, whatever it is waiting in.
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()?;
        let pubsub = |name: String| -> Res<_> {
            Ok(node
                .service_builder(&ServiceName::new(&name)?)
                .publish_subscribe::<[Transition]>()
                .subscriber_max_buffer_size(2)
                .open_or_create()?)
        };
        let event = |name: String| -> Res<_> {
            Ok(node
                .service_builder(&ServiceName::new(&name)?)
                .event()
                .open_or_create()?)
        };
        let out = pubsub(format!("lat/{id}/{me}"))?
            .publisher_builder()
            .initial_max_slice_len(batch)
            .create()?;
        let inp = pubsub(format!("lat/{id}/{peer}"))?
            .subscriber_builder()
            .create()?;
        let wake = match (wait, pipe) {
            (Wait::Busy, _) => Wake::Busy,
            (Wait::Event, _) => Wake::Event(Box::new((
                event(format!("lat/{id}/{me}-ev"))?
                    .notifier_builder()
                    .create()?,
                event(format!("lat/{id}/{peer}-ev"))?
                    .listener_builder()
                    .create()?,
            ))),
            (Wait::Pipe, Some((tx, rx, rx_fd))) => Wake::Pipe { tx, rx, rx_fd },
            (Wait::Pipe, None) => return Err("pipe waiting needs the pong child's pipes".into()),
        };
        Ok(Self {
            out,
            inp,
            wake,
            batch,
            _node: node,
        })
    }

    fn send(&mut self, tag: u32) -> Res<usize> {
        let sample = self.out.loan_slice_uninit(self.batch)?;
        let sample = sample.write_from_fn(|i| Transition {
            action: tag,
            reward: i as f32,
            ..Transition::default()
        });
        let n = sample.send()?;
        match &mut self.wake {
            Wake::Busy => {}
            Wake::Event(ports) => {
                ports.0.notify()?;
            }
            Wake::Pipe { tx, .. } => {
                if n > 0 {
                    tx.write_all(&[1])?;
                    tx.flush()?;
                }
            }
        }
        Ok(n)
    }

    /// Waits for the peer's next message; returns its tag (None after `deadline`, or when
    /// the peer closed its pipe).
    fn recv(&mut self, deadline: Instant) -> Res<Option<u32>> {
        loop {
            // A pipe byte is written after its message is sent: read it first, so every
            // byte is consumed by the message it announces.
            if let Wake::Pipe { rx, rx_fd, .. } = &mut self.wake {
                if !readable_before(*rx_fd, deadline)? {
                    return Ok(None);
                }
                let mut byte = [0u8];
                if rx.read(&mut byte)? == 0 {
                    return Ok(None);
                }
            }
            if let Some(s) = self.inp.receive()? {
                return Ok(s.payload().first().map(|t| t.action));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            match &self.wake {
                Wake::Busy => std::hint::spin_loop(),
                Wake::Event(ports) => {
                    ports.1.timed_wait(|_| {}, Duration::from_millis(10))?;
                }
                Wake::Pipe { .. } => {}
            }
        }
    }
}

fn spawn_self(role: &str, args: &Args, id: &str) -> Res<Child> {
    Ok(Command::new(std::env::current_exe()?)
        .args([
            "--role",
            role,
            "--id",
            id,
            "--batch",
            &args.batch.to_string(),
        ])
        .args(["--wait", wait_name(args.wait)])
        .stdin(if role == "pong" {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(if role == "pong" {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .spawn()?)
}

fn wait_name(w: Wait) -> &'static str {
    match w {
        Wait::Busy => "busy",
        Wait::Event => "event",
        Wait::Pipe => "pipe",
    }
}

fn main() -> Res<()> {
    set_log_level_from_env_or(LogLevel::Error);
    let args = Args::parse();
    match args.role {
        Role::Spin => loop {
            std::hint::spin_loop();
        },
        Role::Pong => {
            // Unbuffered: a buffered reader could hold a byte that poll no longer sees.
            let stdin = std::fs::File::from(std::io::stdin().as_fd().try_clone_to_owned()?);
            let fd = stdin.as_raw_fd();
            let pipe: Pipe = (Box::new(std::io::stdout()), Box::new(stdin), fd);
            let mut side = Side::open(&args.id, "pong", "ping", args.wait, args.batch, Some(pipe))?;
            // Answer until the ping side stops sending for a while.
            while let Some(tag) = side.recv(Instant::now() + Duration::from_secs(5))? {
                while side.send(tag)? == 0 {
                    std::thread::yield_now();
                }
            }
            Ok(())
        }
        Role::Ping => ping(&args),
    }
}

fn ping(args: &Args) -> Res<()> {
    let id = format!("p{}", std::process::id());
    let mut pong = spawn_self("pong", args, &id)?;
    let pipe: Option<Pipe> = match (pong.stdin.take(), pong.stdout.take()) {
        (Some(tx), Some(rx)) => {
            let fd = rx.as_raw_fd();
            Some((Box::new(tx), Box::new(rx), fd))
        }
        _ => None,
    };
    let mut children = vec![pong];
    let mut side = Side::open(&id, "ping", "pong", args.wait, args.batch, pipe)?;
    for _ in 0..args.neighbours {
        children.push(spawn_self("spin", args, &id)?);
    }
    let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let start = Instant::now();
    let mut i: u64 = 0;
    let result: Res<()> = loop {
        if i == args.iterations + 1000 {
            break Ok(());
        }
        let t0 = Instant::now();
        // Until the pong side is connected a send reaches nobody: retry.
        if side.send(i as u32)? == 0 {
            if start.elapsed() > Duration::from_secs(10) {
                break Err("pong side never connected".into());
            }
            std::thread::sleep(Duration::from_millis(1));
            continue;
        }
        match side.recv(Instant::now() + Duration::from_secs(5))? {
            Some(tag) if tag == i as u32 => {}
            Some(tag) => break Err(format!("expected reply {i}, got {tag}").into()),
            None => break Err("pong side stopped answering".into()),
        }
        if i >= 1000 {
            hist.saturating_record(t0.elapsed().as_nanos() as u64 / 2);
        }
        i += 1;
    };
    for c in &mut children {
        let _ = c.kill();
        let _ = c.wait();
    }
    result?;
    let us = |q: f64| hist.value_at_quantile(q) as f64 / 1e3;
    println!(
        "one-way latency of a {}-transition batch ({} bytes), wait {:?}, {} busy neighbours, {} round trips:",
        args.batch,
        args.batch * std::mem::size_of::<Transition>(),
        args.wait,
        args.neighbours,
        hist.len()
    );
    println!(
        "  p50 {:.2} us  p90 {:.2} us  p99 {:.2} us  p99.9 {:.2} us  max {:.2} us",
        us(0.5),
        us(0.9),
        us(0.99),
        us(0.999),
        hist.max() as f64 / 1e3
    );
    Ok(())
}
