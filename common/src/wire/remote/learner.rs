//! The learner's end across hosts: a Zenoh session listening for remote actors.

use super::super::error::{Source, WireError, remote};
use super::super::messages::{BatchHeader, Credits, LAYOUT_VERSION, WeightsHeader};
use super::super::transport::Incoming;
use super::codec::{self, DecodeError};
use super::{RemoteConfig, keys, open_session};
use crate::Transition;
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// One batch from a remote actor, decoded (its header not yet checked by the learner).
#[derive(Debug, Clone, PartialEq)]
pub struct RemoteBatch {
    header: BatchHeader,
    transitions: Vec<Transition>,
}

impl Incoming for RemoteBatch {
    fn header(&self) -> &BatchHeader {
        &self.header
    }

    fn transitions(&self) -> &[Transition] {
        &self.transitions
    }
}

/// What arrived from a remote actor.
#[derive(Debug, Clone, PartialEq)]
pub enum RemoteMessage {
    /// A message that decodes: a claim, a batch, a last message.
    Batch(RemoteBatch),
    /// Bytes that are no message (another layout, a wrong length): to be counted.
    Malformed(DecodeError),
}

/// Remote actors' liveliness, as their tokens say: true while a node's token is there,
/// false once it disappeared. A node never seen is in neither state.
type Liveliness = Arc<Mutex<HashMap<u128, bool>>>;

/// The learner's Zenoh session and its declarations for one run.
pub struct RemoteLearnerLink {
    incoming: Receiver<RemoteMessage>,
    overflowed: Arc<AtomicU64>,
    weights: Publisher<'static>,
    credits: Publisher<'static>,
    /// The credits last published, sent again by [`Self::refresh`].
    latest_credits: ZBytes,
    latest_weights: Arc<Mutex<ZBytes>>,
    /// The version of staged weights not yet published.
    unsent: Option<u64>,
    actors: Liveliness,
    endpoint: String,
    _token: LivelinessToken,
    session: zenoh::Session,
}

impl std::fmt::Debug for RemoteLearnerLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteLearnerLink")
            .field("endpoint", &self.endpoint)
            .finish()
    }
}

/// The queue from Zenoh's receiving threads to the learner: never blocks them. A full
/// queue (a peer sending past its credit) drops the message and counts it; the sender's
/// sequence gap shows what was lost.
fn enqueue(tx: &Sender<RemoteMessage>, overflowed: &AtomicU64, message: RemoteMessage) {
    match tx.try_send(message) {
        Ok(()) | Err(TrySendError::Disconnected(_)) => {}
        Err(TrySendError::Full(_)) => {
            overflowed.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl RemoteLearnerLink {
    /// Listens on `cfg.endpoint` for the remote actors of run `run`: at most `queue`
    /// received messages wait for the learner; `wake` is called after each arrives (it
    /// wakes the learner's sleep on local data).
    pub fn listen(
        run: &str,
        cfg: &RemoteConfig,
        queue: usize,
        wake: impl Fn() + Send + Sync + 'static,
    ) -> Result<Self, WireError> {
        super::super::validate_run_id(run)?;
        let session = open_session(cfg, true)?;
        let (tx, incoming) = bounded(queue.max(1));
        let overflowed = Arc::new(AtomicU64::new(0));
        let counted = Arc::clone(&overflowed);
        let key = keys::all_batches(run);
        session
            .declare_subscriber(&key)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let mut transitions = Vec::new();
                let message = match codec::decode_batch(&bytes, &mut transitions) {
                    Ok(header) => RemoteMessage::Batch(RemoteBatch {
                        header,
                        transitions,
                    }),
                    Err(e) => RemoteMessage::Malformed(e),
                };
                enqueue(&tx, &counted, message);
                wake();
            })
            .background()
            .wait()
            .map_err(remote("subscribing", key))?;
        let latest_weights = Arc::new(Mutex::new(ZBytes::default()));
        let served = Arc::clone(&latest_weights);
        let key = keys::weights(run);
        session
            .declare_queryable(&key)
            .callback(move |query| {
                let latest = served
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .clone();
                if !latest.is_empty() {
                    // A late joiner that is already gone cannot be answered: nothing to do.
                    let _ = query.reply(query.key_expr().clone(), latest).wait();
                }
            })
            .background()
            .wait()
            .map_err(remote("declaring the queryable", key.clone()))?;
        let weights = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(remote("declaring the publisher", key))?;
        // Credits are latest-wins (each message holds every slot's state): dropped under
        // congestion and sent again by `refresh`, so that a cut link can never block the
        // learner, which serves its local actors meanwhile.
        let key = keys::credits(run);
        let credits = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(remote("declaring the publisher", key))?;
        let actors: Liveliness = Arc::default();
        let seen = Arc::clone(&actors);
        let key = keys::all_actors_alive(run);
        session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |sample| {
                if let Some(node) = keys::node_of_token(sample.key_expr().as_str()) {
                    seen.lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .insert(node, sample.kind() == SampleKind::Put);
                }
            })
            .background()
            .wait()
            .map_err(remote("subscribing to liveliness", key))?;
        let key = keys::learner_alive(run);
        let token = session
            .liveliness()
            .declare_token(&key)
            .wait()
            .map_err(remote("declaring the liveliness token", key))?;
        Ok(Self {
            incoming,
            overflowed,
            weights,
            credits,
            latest_credits: ZBytes::default(),
            latest_weights,
            unsent: None,
            actors,
            endpoint: cfg.endpoint.clone(),
            _token: token,
            session,
        })
    }

    /// Where the learner listens.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// The next message from a remote actor, if one arrived.
    #[inline]
    pub fn receive(&self) -> Option<RemoteMessage> {
        self.incoming.try_recv().ok()
    }

    /// Messages dropped so far because the learner's queue was full.
    pub fn overflowed(&self) -> u64 {
        self.overflowed.load(Ordering::Relaxed)
    }

    /// Keeps weights (with the header the local transport sent them with, so that both
    /// carry the same version) as the latest: late joiners' queries get them, and
    /// [`Self::send_weights`] publishes them.
    pub fn stage(&mut self, header: &WeightsHeader, params: &[f32]) {
        let bytes = ZBytes::from(codec::encode_weights(header, params));
        *self
            .latest_weights
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = bytes;
        self.unsent = Some(header.version);
    }

    /// Publishes the staged weights unless they were sent; returns the version sent.
    pub fn send_weights(&mut self) -> Result<Option<u64>, WireError> {
        let Some(version) = self.unsent.take() else {
            return Ok(None);
        };
        let bytes = self
            .latest_weights
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        self.weights
            .put(bytes)
            .wait()
            .map_err(remote("publishing", self.weights.key_expr().to_string()))?;
        Ok(Some(version))
    }

    /// True while staged weights wait to be sent.
    pub fn weights_unsent(&self) -> bool {
        self.unsent.is_some()
    }

    /// Publishes the credits (the learner's pid means nothing on another host: it is
    /// left 0 there).
    pub fn grant(&mut self, credits: &Credits) -> Result<(), WireError> {
        let mut c = *credits;
        c.layout = LAYOUT_VERSION;
        c.learner_pid = 0;
        self.latest_credits = ZBytes::from(codec::encode_credits(&c));
        self.refresh()
    }

    /// Sends the latest credits again: one dropped under congestion is replaced (the
    /// learner calls this every few milliseconds).
    pub fn refresh(&self) -> Result<(), WireError> {
        if self.latest_credits.is_empty() {
            return Ok(());
        }
        self.credits
            .put(self.latest_credits.clone())
            .wait()
            .map_err(remote("publishing", self.credits.key_expr().to_string()))
    }

    /// True once remote node `node` was seen alive and its token has disappeared (its
    /// process died, its host went down, or its link was cut past the lease).
    pub fn is_gone(&self, node: u128) -> bool {
        self.actors
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&node)
            == Some(&false)
    }

    /// True while remote node `node`'s token is there.
    pub fn is_alive(&self, node: u128) -> bool {
        self.actors
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&node)
            == Some(&true)
    }

    /// Closes the session: remote actors see the learner's token disappear at once.
    pub fn close(self) -> Result<(), WireError> {
        self.session
            .close()
            .wait()
            .map_err(|e: Source| WireError::Remote {
                op: "closing the session",
                key: self.endpoint.clone(),
                source: e,
            })
    }
}
