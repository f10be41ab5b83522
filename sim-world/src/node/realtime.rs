//! Real time: the world steps at wall-clock speed × `realtime.speed`, publishes detections
//! and status every `realtime.sample_steps` steps, and applies whatever phase requests arrive
//! on `…/command` as they come. A signal whose controller is gone, or sent nothing for
//! `realtime.controller_silence_s` simulated seconds, runs its own fixed plan until the
//! controller speaks again.

use std::time::{Duration, Instant};

use anyhow::Result;
use fuzzylight_proto::TimeMode;
use fuzzylight_proto::topics::{Role, Stream};
use fuzzylight_proto::{Detections, IntersectionId, Message};
use fuzzylight_runtime::Shutdown;

use super::server::Server;

/// Runs the episode in real time.
pub async fn run(server: &mut Server, shutdown: &Shutdown) -> Result<()> {
    let n = server.intersections();
    let cfg = server.config.realtime.clone();
    let step_wall = Duration::from_secs_f64(server.world_interval() / cfg.speed);
    let mut caches: Vec<Option<(Detections, Message)>> = vec![None; n];
    let start = Instant::now();
    let t0 = server.world.time();
    for side in &mut server.signals {
        side.last_command = Some(t0);
    }
    while server.world.step_count() < server.config.steps {
        let s = server.world.step_count();
        let now = server.world.time();
        for ((role, id), present) in server.presence_changes() {
            let i = id as usize;
            if role == Role::Controller && i < n && !present {
                server.set_local_plan(i, true, "controller gone");
            }
        }
        while let Ok(Some(sample)) = server.commands.try_recv() {
            let key = sample.key_expr().as_str().to_owned();
            let Some((id, Stream::Command)) = server.topics.parse_intersection(&key) else {
                continue;
            };
            let i = id.index();
            if i >= n {
                continue;
            }
            let bytes = sample.payload().to_bytes();
            let request = match fuzzylight_proto::decode(&bytes) {
                Ok(Message::PhaseRequest(r)) => server.check_command(i, Some(&r), None),
                Ok(Message::Sealed(s)) => server.check_command(i, None, Some(&s)),
                Ok(_) => {
                    server.undecodable("command", &"not a phase request");
                    None
                }
                Err(e) => {
                    server.undecodable("command", &e);
                    None
                }
            };
            let Some(request) = request else { continue };
            if server.signals[i].local_plan {
                if !server.controller_present(i) {
                    continue;
                }
                server.set_local_plan(i, false, "controller speaks again");
            }
            if server.apply_request(i, &request) {
                server.signals[i].last_command = Some(now);
            }
        }
        while let Ok(Some(sample)) = server.acks.try_recv() {
            if let Some(a) = server.answer_of(&sample) {
                server.note_controller(
                    a.intersection.index(),
                    a.fallback,
                    (a.fallbacks, a.fallback_decisions, a.rejected),
                );
            }
        }
        for i in 0..n {
            let silent = server.signals[i]
                .last_command
                .is_none_or(|t| now - t > cfg.controller_silence_s);
            if !server.signals[i].local_plan && silent {
                server.set_local_plan(i, true, "controller silent");
            }
        }
        if s.is_multiple_of(cfg.sample_steps) {
            for (i, cache) in caches.iter_mut().enumerate() {
                server.send_inputs(i, cache).await?;
            }
            server
                .tick(
                    TimeMode::Realtime,
                    (0..n).map(|i| IntersectionId(i as u32)).collect(),
                )
                .await?;
        }
        for i in 0..n {
            if server.signals[i].local_plan {
                server.run_local_plan(i);
            }
        }
        server.world.step();
        server.progress();
        let due = start + step_wall.mul_f64((s + 1) as f64);
        tokio::select! {
            _ = tokio::time::sleep_until(due.into()) => {}
            _ = shutdown.wait() => return Ok(()),
        }
    }
    Ok(())
}
