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
}

impl WireError {
    /// True when the user can fix it by choosing another run id: the id is unusable, or
    /// creating the run's services failed (they exist: another learner holds the id).
    pub fn is_usage(&self) -> bool {
        matches!(self, Self::RunId(_) | Self::Create { .. })
    }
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
