//! The human summaries printed at the end of a run.

use crate::config::Hyperparameters;
use crate::engine::RunMetrics;
use crate::engine::ipc::PipelineMetrics;
use crate::engine::outcome::Evaluation;
use crate::rundir::RunDir;

/// Prints the human summary of a run of `h`.
pub(super) fn print_summary(label: &str, h: &Hyperparameters, m: &RunMetrics, dir: &RunDir) {
    dqn_os::outln!("{label}");
    dqn_os::outln!("  stopped because        {}", m.stop_reason.describe());
    let threshold = h.env.spec().reward_threshold;
    match m.evaluation {
        Evaluation::Greedy => dqn_os::outln!(
            "  solved                 {} (some periodic evaluation, {} greedy episodes every {} env steps, reached a mean of {threshold})",
            if m.solved { "yes" } else { "no" },
            h.eval_episodes,
            h.eval_every
        ),
        Evaluation::ActorEpisodes => dqn_os::outln!(
            "  solved                 not judged (an env the learner does not step: it plays no episodes of {})",
            h.env
        ),
    }
    if let (Some(steps), Some(secs)) = (m.env_steps_to_solve, m.seconds_to_solve) {
        dqn_os::outln!("  to solve               {steps} env steps, {secs:.2} s");
    }
    if let Some(mean) = m.final_eval_mean_return {
        let over = match m.evaluation {
            Evaluation::Greedy => "greedy episodes",
            Evaluation::ActorEpisodes => "of the actors' latest training episodes",
        };
        let verdict = match m.evaluation {
            Evaluation::Greedy if mean >= threshold => format!(" (at least {threshold})"),
            Evaluation::Greedy => format!(" (below {threshold})"),
            Evaluation::ActorEpisodes => String::new(),
        };
        dqn_os::outln!(
            "  final eval             {mean:.1} mean return over {} {over}{verdict}",
            m.final_eval_episodes
        );
    } else {
        let why = match m.evaluation {
            Evaluation::Greedy => "the run diverged or was stopped first",
            Evaluation::ActorEpisodes => "no actor finished an episode",
        };
        dqn_os::outln!("  final eval             none ({why})");
    }
    dqn_os::outln!(
        "  env steps              {} ({:.0}/s)",
        m.env_steps,
        m.env_steps_per_second
    );
    dqn_os::outln!(
        "  updates                {} ({:.0}/s)",
        m.updates,
        m.updates_per_second
    );
    dqn_os::outln!("  episodes               {}", m.episodes);
    dqn_os::outln!("  wall seconds           {:.2}", m.wall_seconds);
    if let (Some(ret), Some(step)) = (m.best_eval_mean_return, m.best_eval_env_step) {
        dqn_os::outln!("  best eval              {ret:.1} at env step {step} (best.safetensors)");
    }
    if let Some(f) = m.evals_at_threshold_after_first_solve {
        dqn_os::outln!(
            "  stayed solved          {:.0}% of the evaluations after the first solve",
            100.0 * f
        );
    }
    dqn_os::outln!(
        "  latency (us)           {:>8} {:>8} {:>8} {:>8} {:>8}",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "max"
    );
    for (name, p) in [
        ("train_step", &m.train_step),
        ("replay_sample", &m.replay_sample),
        ("replay_update", &m.replay_update),
    ] {
        if p.count > 0 {
            dqn_os::outln!(
                "    {name:<20} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
                p.p50,
                p.p90,
                p.p99,
                p.p999,
                p.max
            );
        }
    }
    dqn_os::outln!("  run directory          {}", dir.path().display());
}

/// Prints the transport table of an ipc run.
pub(super) fn print_pipeline(p: &PipelineMetrics) {
    dqn_os::outln!(
        "  transitions            {} sent, {} received ({} stored, {} left in n-step windows, {} rejected as invalid, {} discarded after the budget), {} dropped; {} refused by the actors before sending",
        p.transitions_sent,
        p.transitions_received,
        p.transitions_stored,
        p.transitions_pending,
        p.transitions_rejected,
        p.transitions_discarded,
        p.transitions_dropped,
        p.transitions_rejected_by_actors
    );
    let refused = p.batches_bad_layout + p.batches_bad_header + p.batches_unclaimed;
    if p.actor_restarts + p.actors_stalled + p.claims_refused + refused > 0 {
        dqn_os::outln!(
            "  actors                 {} restarted, {} stalled, {} claims refused; messages refused: {} of another layout, {} with a bad header, {} from a non-owner",
            p.actor_restarts,
            p.actors_stalled,
            p.claims_refused,
            p.batches_bad_layout,
            p.batches_bad_header,
            p.batches_unclaimed
        );
    }
    if let Some(r) = &p.remote_refused {
        let tls = r.tls_handshakes.unwrap_or(0);
        let any = tls + r.unauthenticated + r.oversized + r.flooded + r.overflowed;
        if any + p.batches_over_credit + p.batches_replayed > 0 {
            let first = r
                .first_tls_refusal
                .as_ref()
                .map_or_else(String::new, |why| format!(" (first: {why})"));
            dqn_os::outln!(
                "  remote peers refused   {tls} TLS connections{first}; messages: {} without the run secret's tag, {} oversized, {} past the slot's share of the queue, {} on a full queue, {} batches beyond credit, {} sent again",
                r.unauthenticated,
                r.oversized,
                r.flooded,
                r.overflowed,
                p.batches_over_credit,
                p.batches_replayed
            );
        }
    }
    dqn_os::outln!(
        "  {:<8} {:<9} {:>10} {:>10} {:>9} {:>12} {:>14}",
        "actor",
        "via",
        "sent",
        "received",
        "dropped",
        "env steps",
        "env steps/s"
    );
    for a in &p.actors {
        dqn_os::outln!(
            "  {:<8} {:<9} {:>10} {:>10} {:>9} {:>12} {:>14.0}",
            a.index,
            a.transport.name(),
            a.batches_sent,
            a.batches_received,
            a.batches_dropped,
            a.env_steps,
            a.env_steps_per_second
        );
    }
    dqn_os::outln!(
        "  {:<22} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "max"
    );
    for (name, q) in [
        ("batch_transit_us", &p.batch_transit_us),
        ("weight_staleness_us", &p.weight_staleness_us),
        ("policy_lag (versions)", &p.policy_lag),
    ] {
        dqn_os::outln!(
            "  {name:<22} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            q.p50,
            q.p90,
            q.p99,
            q.p999,
            q.max
        );
    }
    for t in &p.transports {
        for (what, q) in [
            ("credit_rtt_us", &t.credit_round_trip_us),
            ("weights_rtt_us", &t.weights_round_trip_us),
        ] {
            let name = format!("{what} {}", t.transport.name());
            dqn_os::outln!(
                "  {name:<22} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
                q.p50,
                q.p90,
                q.p99,
                q.p999,
                q.max
            );
        }
    }
}
