//! `learner tls-certs`: a CA and a learner/actor certificate pair for remote actors
//! over TLS.

use super::Error;
use crate::certs;
use std::path::PathBuf;

/// Arguments of `learner tls-certs`.
#[derive(Debug, clap::Args)]
pub struct TlsCertsArgs {
    /// Directory to write the set into (created if needed; existing files are never
    /// overwritten).
    #[arg(long)]
    out: PathBuf,
    /// Host names and addresses the remote actors reach the learner at: its certificate
    /// names them, and an actor checks the name it connects to (quic/HOST:PORT).
    #[arg(long, value_delimiter = ',', default_value = "localhost,127.0.0.1,::1")]
    hosts: Vec<String>,
}

/// Writes the set and says which files go where.
pub(super) fn run(args: TlsCertsArgs) -> Result<(), Error> {
    certs::create(&args.out, &args.hosts)?;
    let f = |name: &str| args.out.join(name).display().to_string();
    let secret = f("run-secret");
    dqn_os::outln!(
        "wrote a CA, certificates for {} and a run secret into {}\n  learner: --tls-ca {} --tls-cert {} --tls-key {} --run-secret-file {secret}\n  actors:  --tls-ca {} --tls-cert {} --tls-key {} --run-secret-file {secret}\nkeep {} (it signs certificates), the *-key.pem files and run-secret private (mode 0600); copy ca.pem, the actor's pair and run-secret to the actors' hosts",
        args.hosts.join(", "),
        args.out.display(),
        f("ca.pem"),
        f("learner.pem"),
        f("learner-key.pem"),
        f("ca.pem"),
        f("actor.pem"),
        f("actor-key.pem"),
        f("ca-key.pem"),
    );
    Ok(())
}
