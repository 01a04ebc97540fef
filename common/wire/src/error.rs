//! What can go wrong on the wire, typed by operation (iceoryx2's own errors kept as sources).

/// An iceoryx2 error, boxed so that one variant can carry any of its per-operation enums.
pub type Source = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A transport operation that failed.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// The run id cannot be part of a service name.
    #[error(transparent)]
    RunId(#[from] RunIdError),
    /// This process could not become an iceoryx2 node.
    #[error("creating the iceoryx2 node: {0}")]
    Node(#[source] Source),
    /// iceoryx2's directory belongs to another user, so this process cannot use it.
    #[error(
        "iceoryx2 keeps its state in {dir}, which this user (uid {uid}) cannot write: it belongs to uid {owner}; run as that user, or remove {dir} (or make it writable) while no run uses it"
    )]
    NodeDir {
        /// The directory.
        dir: String,
        /// This process's user.
        uid: u32,
        /// The directory's owner.
        owner: u32,
    },
    /// A run's service could not be created: usually another learner holds the run id.
    #[error("creating the {service} service of run '{run}': {source}")]
    Create {
        /// Which service.
        service: &'static str,
        /// The run id.
        run: String,
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be made.
    #[error("creating the {port} of the {service} service: {source}")]
    Port {
        /// Which service.
        service: &'static str,
        /// Which port.
        port: &'static str,
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
    /// Sending, receiving, loaning, notifying or waiting failed.
    #[error("{op} on the {service} service: {source}")]
    Io {
        /// Which service.
        service: &'static str,
        /// The operation.
        op: &'static str,
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
    /// A Zenoh session could not be opened: a bad endpoint, a port in use (listening),
    /// nobody listening there (connecting).
    #[error("{} {endpoint}: {source}", if *listening { "listening on" } else { "connecting to" })]
    Session {
        /// The endpoint.
        endpoint: String,
        /// Listening (the learner) or connecting (an actor).
        listening: bool,
        /// Zenoh's error.
        #[source]
        source: Source,
    },
    /// A Zenoh operation (declaring a key, publishing, querying) failed.
    #[error("{op} on {key}: {source}")]
    Remote {
        /// The operation.
        op: &'static str,
        /// The key expression.
        key: String,
        /// Zenoh's error.
        #[source]
        source: Source,
    },
}

impl WireError {
    /// True when the user can fix it by choosing another run id or endpoint: the id is
    /// unusable, creating the run's services failed (they exist: another learner holds
    /// the id), or the endpoint to listen on cannot be (a port in use).
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            Self::RunId(_)
                | Self::Create { .. }
                | Self::Session {
                    listening: true,
                    ..
                }
        )
    }
}

/// The error of a failed node creation: a directory this user cannot write when that is
/// the cause, else iceoryx2's own error.
pub(crate) fn node_failure<E: std::error::Error + Send + Sync + 'static>(e: E) -> WireError {
    use std::os::unix::fs::MetadataExt;
    let root = iceoryx2::config::Config::global_config()
        .global
        .root_path()
        .to_string();
    let root = root.trim_end_matches('/').to_string();
    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    if let Ok(meta) = std::fs::metadata(&root) {
        let writable = meta.uid() == uid || meta.mode() & 0o002 != 0 || uid == 0;
        if !writable {
            return WireError::NodeDir {
                dir: root,
                uid,
                owner: meta.uid(),
            };
        }
    }
    WireError::Node(Box::new(e))
}

/// A run id that cannot be used in service names.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("run id '{0}' must be 1-64 characters of A-Z, a-z, 0-9, '_' or '-'")]
pub struct RunIdError(pub String);

/// Builds a [`WireError::Io`] from an iceoryx2 error.
pub(crate) fn io<E: std::error::Error + Send + Sync + 'static>(
    service: &'static str,
    op: &'static str,
) -> impl FnOnce(E) -> WireError {
    move |e| WireError::Io {
        service,
        op,
        source: Box::new(e),
    }
}

/// Builds a [`WireError::Remote`] from a Zenoh error.
#[cfg(feature = "remote")]
pub(crate) fn remote(op: &'static str, key: impl Into<String>) -> impl FnOnce(Source) -> WireError {
    let key = key.into();
    move |source| WireError::Remote { op, key, source }
}

/// Builds a [`WireError::Port`] from an iceoryx2 error.
pub(crate) fn port<E: std::error::Error + Send + Sync + 'static>(
    service: &'static str,
    port: &'static str,
) -> impl FnOnce(E) -> WireError {
    move |e| WireError::Port {
        service,
        port,
        source: Box::new(e),
    }
}
