//! An actor's end of the wire: it opens the learner's services and holds the actor-side
//! ports: transitions out, weights and credits in, a wake-up event each way.

use super::error::{WireError, io};
use super::liveness::{LOOK_EVERY, ProcessWatch};
use super::messages::{BatchHeader, Kind, MAX_ACTORS, SlotCredits, WeightsHeader, node_words};
use super::services::{Ipc, credits, events, transitions, weights};
use super::transport::{
    self, ActorTransport, BatchSource, Claimed, Credit, Farewell, LinkConfig, LinkError, SlotView,
    WeightsPoll,
};
use crate::RecordLayout;
use dqn_nn::QNetwork;
use iceoryx2::node::Node;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// How long an idle actor sleeps before it looks at the learner's liveness again.
const IDLE_WAIT: Duration = Duration::from_millis(500);

/// The open ports of one actor.
pub struct ActorLink {
    batches: transitions::Sender,
    weights: weights::Receiver,
    data_ready: Notifier<Ipc>,
    credits: credits::Receiver,
    credits_ready: Listener<Ipc>,
    slot: Cell<SlotView>,
    /// The records this actor's env makes.
    layout: RecordLayout,
    /// One record, written by the batch's source and copied into the loaned sample.
    record: std::cell::RefCell<Vec<f32>>,
    index: usize,
    run: String,
    env: dqn_env::EnvId,
    connect_timeout: Duration,
    /// The learner's pid, from its weights (0 until the first weights arrive); shared with
    /// the send path's back-pressure handler.
    learner_pid: Arc<AtomicU32>,
    /// Looks at the learner's process before each batch, at most every [`LOOK_EVERY`].
    learner_watch: ProcessWatch,
    node_id: u128,
    _node: Node<Ipc>,
}

impl std::fmt::Debug for ActorLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActorLink")
            .field("run", &self.run)
            .field("index", &self.index)
            .finish()
    }
}

/// Retries `open` until it succeeds or `timeout` (counted from `start`) passes.
fn open_until<T>(
    cfg: &LinkConfig,
    start: Instant,
    what: &str,
    mut open: impl FnMut() -> Result<T, WireError>,
) -> Result<T, LinkError> {
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) if start.elapsed() >= cfg.connect_timeout => {
                return Err(LinkError::NoLearner {
                    run: cfg.run.clone(),
                    secs: start.elapsed().as_secs_f64(),
                    detail: format!("{what}: {e}"),
                });
            }
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

impl ActorLink {
    /// Opens the learner's services of `cfg.run`, waiting up to `cfg.connect_timeout`.
    pub fn connect(cfg: &LinkConfig) -> Result<Self, LinkError> {
        super::validate_run_id(&cfg.run).map_err(WireError::from)?;
        if cfg.index as usize >= MAX_ACTORS {
            return Err(LinkError::BadIndex(cfg.index));
        }
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(super::error::node_failure)?;
        let start = Instant::now();
        let run = cfg.run.as_str();
        let t_service = open_until(cfg, start, "transitions service", || {
            transitions::open(&node, run)
        })?;
        let w_service = open_until(cfg, start, "weights service", || weights::open(&node, run))?;
        let data = open_until(cfg, start, "data-ready service", || {
            events::open_data_ready(&node, run)
        })?;
        let c_service = open_until(cfg, start, "credits service", || credits::open(&node, run))?;
        let slots = t_service.static_config().max_publishers();
        if cfg.index as usize >= slots {
            return Err(LinkError::NoSuchSlot {
                index: cfg.index,
                slots: slots as u32,
            });
        }
        let c_ready = open_until(cfg, start, "credits-ready service", || {
            events::open_credits_ready(&node, run, cfg.index as usize)
        })?;
        let full = |e: WireError| {
            let in_use = t_service.dynamic_config().number_of_publishers() >= slots;
            if in_use {
                LinkError::Full {
                    run: cfg.run.clone(),
                    slots,
                }
            } else {
                LinkError::Wire(e)
            }
        };
        let learner_pid = Arc::new(AtomicU32::new(0));
        let pid = Arc::clone(&learner_pid);
        let watch = ProcessWatch::new(Duration::ZERO);
        let learner_alive = move || {
            let p = pid.load(Ordering::Relaxed);
            (p == 0 || watch.alive_now(p)) && !dqn_os::signal::termination_requested()
        };
        let layout = RecordLayout::of_env(cfg.env)
            .map_err(|e| LinkError::Incompatible(format!("this actor's env: {e}")))?;
        let batches = transitions::publisher(
            &t_service,
            cfg.batch_size,
            layout,
            cfg.send_timeout,
            learner_alive,
        )
        .map_err(full)?;
        let weights = weights::subscriber(&w_service).map_err(full)?;
        let credits = credits::subscriber(&c_service).map_err(full)?;
        let link = Self {
            batches,
            weights,
            data_ready: events::notifier(&data, "data-ready").map_err(full)?,
            credits,
            credits_ready: events::listener(&c_ready, "credits-ready").map_err(full)?,
            slot: Cell::new(SlotView::default()),
            layout,
            record: std::cell::RefCell::new(vec![0.0; layout.stride()]),
            index: cfg.index as usize,
            run: cfg.run.clone(),
            env: cfg.env,
            connect_timeout: cfg.connect_timeout,
            learner_pid,
            learner_watch: ProcessWatch::new(LOOK_EVERY),
            node_id: node.id().value(),
            _node: node,
        };
        // A publisher delivers nothing until it is connected to the subscriber: wait for
        // the learner's subscriber before the first send.
        open_until(cfg, start, "learner subscriber", || {
            if t_service.dynamic_config().number_of_subscribers() > 0 {
                Ok(())
            } else {
                Err(WireError::Io {
                    service: "transitions",
                    op: "finding the learner's subscriber",
                    source: "none yet".into(),
                })
            }
        })?;
        Ok(link)
    }

    /// Fails if the learner's process is known and `alive` says it is not.
    fn learner_gone(&self, alive: impl Fn(u32) -> bool) -> Result<(), LinkError> {
        let pid = self.learner_pid.load(Ordering::Relaxed);
        if pid != 0 && !alive(pid) {
            return Err(LinkError::LearnerGone(format!(
                "learner process {pid} exited"
            )));
        }
        Ok(())
    }

    /// Reads the newest credits, if any arrived.
    fn newest_credits(&self) -> Result<Option<SlotCredits>, LinkError> {
        let mut newest = None;
        while let Some(sample) = self.credits.receive().map_err(io("credits", "receiving"))? {
            let header = *sample.user_header();
            transport::check_credits_layout(&header)?;
            newest = Some(SlotCredits {
                header,
                slot: sample.payload().get(self.index).copied(),
            });
        }
        if let Some(c) = &newest {
            let mut view = self.slot.get();
            view.apply(c);
            self.slot.set(view);
            if c.header.learner_pid != 0 {
                self.learner_pid
                    .store(c.header.learner_pid, Ordering::Relaxed);
            }
        }
        Ok(newest)
    }

    /// Sleeps on this slot's credits event (a signal cutting it short is a wake-up); it
    /// wakes at least every [`IDLE_WAIT`] to look at the learner's liveness.
    fn sleep_on_credits(&self) -> Result<(), LinkError> {
        match self.credits_ready.timed_wait(|_| {}, IDLE_WAIT) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(io("credits-ready", "waiting")(e).into()),
        }
    }
}

impl ActorTransport for ActorLink {
    fn node_id(&self) -> u128 {
        self.node_id
    }

    /// Fails once the learner process is gone (known from its weights and credits),
    /// looking now.
    fn check_alive(&self) -> Result<(), LinkError> {
        self.learner_gone(|pid| self.learner_watch.alive_now(pid))
    }

    /// [`Self::check_alive`] by a look at most [`LOOK_EVERY`] old (it runs before every
    /// batch), and fails once a signal asked this actor to stop.
    fn check_learner(&self) -> Result<(), LinkError> {
        self.learner_gone(|pid| self.learner_watch.alive(pid))?;
        if dqn_os::signal::termination_requested() {
            return Err(LinkError::Interrupted);
        }
        Ok(())
    }

    /// Sends the claim (after the first weights arrived) and waits up to the connect
    /// timeout for the learner's answer.
    fn claim(
        &self,
        generation: u32,
        batch_size: usize,
        net: &dqn_nn::NetShape,
    ) -> Result<Claimed, LinkError> {
        let who = transport::Claimant {
            run: &self.run,
            index: self.index,
            env: self.env,
            timeout: self.connect_timeout,
            generation,
            batch_size,
            net,
        };
        transport::claim_slot(
            self,
            &who,
            || self.newest_credits(),
            || self.sleep_on_credits(),
        )
    }

    /// Waits, asleep on this slot's credits event. Newer weights do not wake it: the
    /// caller takes the newest when it starts the batch. It waits as long as the learner
    /// process lives: a learner that is busy (or paused) is not gone.
    fn wait_for_credit(&self, seq: u64) -> Result<Credit, LinkError> {
        loop {
            self.newest_credits()?;
            if let Some(answer) = self.slot.get().credit(seq, self.node_id, self.index) {
                return answer;
            }
            self.check_learner()?;
            self.sleep_on_credits()?;
        }
    }

    fn wait_for_weights(&self, net: &mut QNetwork) -> Result<WeightsHeader, LinkError> {
        let start = Instant::now();
        loop {
            match self.poll_weights(net, 0)? {
                WeightsPoll::Applied(h) => return Ok(h),
                WeightsPoll::Stop => {
                    return Err(LinkError::LearnerGone(format!(
                        "run '{}' was stopping when this actor joined",
                        self.run
                    )));
                }
                WeightsPoll::Unchanged if start.elapsed() >= self.connect_timeout => {
                    return Err(LinkError::NoLearner {
                        run: self.run.clone(),
                        secs: start.elapsed().as_secs_f64(),
                        detail: "no weights published".into(),
                    });
                }
                WeightsPoll::Unchanged => {
                    self.check_learner()?;
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        }
    }

    fn poll_weights(&self, net: &mut QNetwork, current: u64) -> Result<WeightsPoll, LinkError> {
        let mut newest = None;
        while let Some(sample) = self.weights.receive().map_err(io("weights", "receiving"))? {
            newest = Some(sample);
        }
        let Some(sample) = newest else {
            return Ok(WeightsPoll::Unchanged);
        };
        let h = *sample.user_header();
        transport::check_weights(&h, &self.run, self.env)?;
        self.learner_pid.store(h.learner_pid, Ordering::Relaxed);
        transport::apply_weights(&h, sample.payload(), net, current)
    }

    /// Loans a batch, writes `count` records from `source` into shared memory (each
    /// through one record's buffer, which stays in the L1 cache), lets the source
    /// complete the header, stamps it with this actor's node id, sends it and wakes the
    /// learner.
    fn send_batch(
        &self,
        count: usize,
        header: &mut BatchHeader,
        source: &mut dyn BatchSource,
    ) -> Result<bool, LinkError> {
        let stride = self.layout.stride();
        let mut sample = self
            .batches
            .loan_slice_uninit(count.saturating_mul(stride))
            .map_err(io("transitions", "loaning"))?;
        let mut record = self.record.borrow_mut();
        for slot in sample.payload_mut().chunks_exact_mut(stride) {
            source.next(&mut record);
            for (word, &value) in slot.iter_mut().zip(record.iter()) {
                word.write(value);
            }
        }
        // SAFETY: the chunks above cover the payload (its length is `count * stride`)
        // and each was written in full.
        let mut sample = unsafe { sample.assume_init() };
        source.finish(header);
        header.node = node_words(self.node_id);
        *sample.user_header_mut() = *header;
        let Ok(receivers) = sample.send() else {
            self.check_learner()?;
            return Err(LinkError::LearnerGone(
                "its transitions queue stayed full".into(),
            ));
        };
        self.data_ready
            .notify()
            .map_err(io("data-ready", "notifying"))?;
        Ok(receivers > 0)
    }

    fn send_last(&self, header: &BatchHeader) -> Result<(), LinkError> {
        let mut header = *header;
        header.kind = Kind::Last as u32;
        self.send_batch(0, &mut header, &mut Farewell)?;
        Ok(())
    }
}
