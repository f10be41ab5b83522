//! Lockstep: the world advances step `s` only when every controller that owes a decision at
//! `s` has answered, or its deadline passed (counted). See [`fuzzylight_proto::lockstep`] for the
//! protocol. A fault-free run makes the same engine calls in the same order as the in-process
//! episode, so its metrics and state hash are equal bit for bit.
//!
//! Presence changes make the affected controller due at once: when its sensor vanishes or
//! returns, the controller decides at the next step (and so falls back, or returns to adaptive
//! control, within one simulated step of the world seeing it); when the controller itself
//! vanishes the signal runs its own fixed plan until it returns.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use fuzzylight_proto::TimeMode;
use fuzzylight_proto::lockstep::ControllerAck;
use fuzzylight_proto::topics::Role;
use fuzzylight_proto::{Detections, Envelope, IntersectionId};
use fuzzylight_runtime::Shutdown;
use tracing::debug;

use super::server::Server;

/// Runs the episode in lockstep.
pub async fn run(server: &mut Server, shutdown: &Shutdown) -> Result<()> {
    let n = server.intersections();
    let grid = server.config.decision_steps;
    let cfg = server.config.lockstep.clone();
    let deadline = Duration::from_millis(cfg.step_deadline_ms);
    let retransmit = Duration::from_millis(cfg.retransmit_ms.max(1));
    let pace = Duration::from_secs_f64(cfg.min_step_ms.max(0.0) / 1000.0);
    let mut caches: Vec<Option<(Detections, Envelope)>> = vec![None; n];
    let mut paced = Instant::now();
    while server.world.step_count() < server.config.steps {
        if shutdown.is_triggered() {
            return Ok(());
        }
        let s = server.world.step_count();
        apply_presence(server);
        server.signals.begin_step(s);
        drain_late_answers(server, s);
        let due = server.signals.due(s);
        server.keep_frames(&due);
        if !due.is_empty() {
            let answers =
                collect_answers(server, &due, &mut caches, deadline, retransmit, shutdown).await?;
            let Some(mut answers) = answers else {
                return Ok(());
            };
            for &i in &due {
                match answers[i].take() {
                    Some(a) => {
                        server.signals.answer(&mut server.world, i, &a);
                    }
                    None => server.signals.missed(i, s),
                }
            }
        }
        for (i, cache) in caches.iter_mut().enumerate() {
            if server.signals.local_plan(i)
                && s.is_multiple_of(grid)
                && server.controller_present(i)
            {
                // Probe: a controller that answers again gets its signal back.
                server.send_inputs(i, cache).await?;
            }
        }
        server.signals.run_local_plans(&mut server.world);
        server.publish_signal_events();
        server.step_world().await?;
        server.progress();
        if !pace.is_zero() {
            paced += pace;
            tokio::select! {
                _ = tokio::time::sleep_until(paced.into()) => {}
                _ = shutdown.wait() => return Ok(()),
            }
        }
    }
    Ok(())
}

/// Applies presence changes: a vanished controller hands its signal the fixed plan; a
/// returning controller, or a sensor that comes or goes, makes the controller due at once.
fn apply_presence(server: &mut Server) {
    let n = server.intersections();
    let s = server.world.step_count();
    for ((role, id), present) in server.presence_changes() {
        let i = id as usize;
        if i >= n {
            continue;
        }
        match role {
            Role::Controller => server.signals.controller_presence(i, s, present),
            Role::Sensor => server.signals.poke(i),
            _ => {}
        }
    }
}

/// Answers that arrive while a signal runs its own plan bring the controller back.
fn drain_late_answers(server: &mut Server, s: u64) {
    while let Ok(Some(sample)) = server.acks.try_recv() {
        if let Some(a) = server.answer_of(&sample) {
            let i = a.intersection.index();
            if i < server.intersections() {
                let present = server.controller_present(i);
                server.signals.late_answer(i, s, present);
            }
        }
    }
}

/// Sends the due intersections' inputs and waits for their answers; `None` on shutdown.
async fn collect_answers(
    server: &mut Server,
    due: &[usize],
    caches: &mut [Option<(Detections, Envelope)>],
    deadline: Duration,
    retransmit: Duration,
    shutdown: &Shutdown,
) -> Result<Option<Vec<Option<ControllerAck>>>> {
    let s = server.world.step_count();
    let n = server.intersections();
    let sent = Instant::now();
    for &i in due {
        server.send_inputs(i, &mut caches[i]).await?;
    }
    let due_ids = due.iter().map(|&i| IntersectionId(i as u32)).collect();
    server.tick(TimeMode::Lockstep, due_ids).await?;
    let mut answers: Vec<Option<ControllerAck>> = vec![None; n];
    let mut waiting: Vec<usize> = due.to_vec();
    let give_up = Instant::now() + deadline;
    let mut resend = Instant::now() + retransmit;
    while !waiting.is_empty() {
        let wake = give_up.min(resend);
        let received = tokio::select! {
            r = tokio::time::timeout_at(wake.into(), server.acks.recv_async()) => r,
            _ = shutdown.wait() => return Ok(None),
        };
        match received {
            Ok(Ok(sample)) => {
                // Presence changes seen so far take effect before the answer, which may follow
                // from one (a controller whose sensor vanished answers by its fixed plan): the
                // world's events keep their causal order, the loss first, then the fallback.
                apply_presence(server);
                waiting.retain(|&w| !server.signals.local_plan(w));
                match server.answer_of(&sample) {
                    Some(a) if a.step == s => {
                        let i = a.intersection.index();
                        if let Some(k) = waiting.iter().position(|&w| w == i) {
                            waiting.swap_remove(k);
                            answers[i] = Some(a);
                            server.answer_ms.push(sent.elapsed().as_secs_f64() * 1e3);
                        }
                    }
                    Some(a) => debug!(step = a.step, now = s, "stale answer ignored"),
                    None => {}
                }
            }
            Ok(Err(e)) => bail!("the answer subscriber closed: {e}"),
            Err(_) => {
                let now = Instant::now();
                if now >= give_up {
                    break;
                }
                // A controller that vanished is not waited for: its signal takes over.
                apply_presence(server);
                waiting.retain(|&w| !server.signals.local_plan(w));
                for &i in &waiting {
                    server.send_inputs(i, &mut caches[i]).await?;
                    server.report.retransmissions += 1;
                }
                resend = now + retransmit;
            }
        }
    }
    Ok(Some(answers))
}
