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
use fuzzylight_proto::{Detections, IntersectionId, Message};
use fuzzylight_runtime::Shutdown;
use tracing::{debug, warn};

use super::server::Server;

/// Runs the episode in lockstep.
pub async fn run(server: &mut Server, shutdown: &Shutdown) -> Result<()> {
    let n = server.intersections();
    let grid = server.config.decision_steps;
    let cfg = server.config.lockstep.clone();
    let deadline = Duration::from_millis(cfg.step_deadline_ms);
    let retransmit = Duration::from_millis(cfg.retransmit_ms.max(1));
    let pace = Duration::from_secs_f64(cfg.min_step_ms.max(0.0) / 1000.0);
    let mut next_due = vec![0u64; n];
    let mut pokes = vec![false; n];
    let mut caches: Vec<Option<(Detections, Message)>> = vec![None; n];
    let mut paced = Instant::now();
    while server.world.step_count() < server.config.steps {
        if shutdown.is_triggered() {
            return Ok(());
        }
        let s = server.world.step_count();
        apply_presence(server, &mut pokes);
        for i in 0..n {
            if std::mem::take(&mut pokes[i]) {
                next_due[i] = next_due[i].min(s);
            }
        }
        drain_late_answers(server, &mut next_due, s);
        let due: Vec<usize> = (0..n)
            .filter(|&i| !server.signals[i].local_plan && next_due[i] <= s)
            .collect();
        if !due.is_empty() {
            let answers = collect_answers(
                server,
                &due,
                &mut caches,
                &mut pokes,
                deadline,
                retransmit,
                shutdown,
            )
            .await?;
            let Some(mut answers) = answers else {
                return Ok(());
            };
            for &i in &due {
                match answers[i].take() {
                    Some(a) => {
                        server.signals[i].misses = 0;
                        if let Some(request) =
                            server.check_command(i, a.request.as_ref(), a.command.as_ref())
                        {
                            server.apply_request(i, &request);
                        }
                        next_due[i] = a.next_due.max(s + 1);
                        if std::mem::take(&mut pokes[i]) {
                            // Its sensor came or went while it decided: ask again at once.
                            next_due[i] = s + 1;
                        }
                        server.note_controller(
                            i,
                            a.fallback,
                            (a.fallbacks, a.fallback_decisions, a.rejected),
                        );
                    }
                    None if server.signals[i].local_plan => {}
                    None => {
                        server.report.missed_deadlines += 1;
                        server.signals[i].misses += 1;
                        warn!(intersection = i, step = s, "controller missed its deadline");
                        next_due[i] = next_grid(s + 1, grid);
                        if server.signals[i].misses >= cfg.misses_to_fallback {
                            server.set_local_plan(i, true, "controller missed its deadline");
                        }
                    }
                }
            }
        }
        for (i, cache) in caches.iter_mut().enumerate() {
            if server.signals[i].local_plan {
                if s.is_multiple_of(grid) && server.controller_present(i) {
                    // Probe: a controller that answers again gets its signal back.
                    server.send_inputs(i, cache).await?;
                }
                server.run_local_plan(i);
            }
        }
        server.world.step();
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

/// The first grid step at or after `s`.
fn next_grid(s: u64, grid: u64) -> u64 {
    s.div_ceil(grid) * grid
}

/// Applies presence changes: a vanished controller hands its signal the fixed plan; a
/// returning controller, or a sensor that comes or goes, makes the controller due at once
/// (`pokes`).
fn apply_presence(server: &mut Server, pokes: &mut [bool]) {
    let n = pokes.len();
    for ((role, id), present) in server.presence_changes() {
        let i = id as usize;
        if i >= n {
            continue;
        }
        match role {
            Role::Controller if !present => server.set_local_plan(i, true, "controller gone"),
            Role::Controller => {
                server.set_local_plan(i, false, "controller back");
                pokes[i] = true;
            }
            Role::Sensor => pokes[i] = true,
            _ => {}
        }
    }
}

/// Answers that arrive while a signal runs its own plan bring the controller back.
fn drain_late_answers(server: &mut Server, next_due: &mut [u64], s: u64) {
    while let Ok(Some(sample)) = server.acks.try_recv() {
        if let Some(a) = server.answer_of(&sample) {
            let i = a.intersection.index();
            if i < next_due.len() && server.signals[i].local_plan && server.controller_present(i) {
                server.set_local_plan(i, false, "controller answers again");
                next_due[i] = s;
            }
        }
    }
}

/// Sends the due intersections' inputs and waits for their answers; `None` on shutdown.
async fn collect_answers(
    server: &mut Server,
    due: &[usize],
    caches: &mut [Option<(Detections, Message)>],
    pokes: &mut [bool],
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
            Ok(Ok(sample)) => match server.answer_of(&sample) {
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
            },
            Ok(Err(e)) => bail!("the answer subscriber closed: {e}"),
            Err(_) => {
                let now = Instant::now();
                if now >= give_up {
                    break;
                }
                // A controller that vanished is not waited for: its signal takes over.
                apply_presence(server, pokes);
                waiting.retain(|&w| !server.signals[w].local_plan);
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

#[cfg(test)]
mod tests {
    use super::next_grid;

    #[test]
    fn next_grid_rounds_up() {
        assert_eq!(next_grid(0, 15), 0);
        assert_eq!(next_grid(1, 15), 15);
        assert_eq!(next_grid(15, 15), 15);
        assert_eq!(next_grid(16, 15), 30);
    }
}
