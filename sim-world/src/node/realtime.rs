//! Real time: the world steps at wall-clock speed × `realtime.speed`, publishes detections
//! and status every `realtime.sample_steps` steps, and applies whatever phase requests arrive
//! on `…/command` as they come. A signal whose controller is gone, or sent nothing for
//! `realtime.controller_silence_s` simulated seconds, runs its own fixed plan until the
//! controller speaks again.

use std::time::{Duration, Instant};

use anyhow::Result;
use fuzzylight_proto::TimeMode;
use fuzzylight_proto::topics::{Role, Stream};
use fuzzylight_proto::{Detections, Envelope, IntersectionId, Message};
use fuzzylight_runtime::Shutdown;

use crate::Command;

use super::server::Server;

/// Runs the episode in real time.
pub async fn run(server: &mut Server, shutdown: &Shutdown) -> Result<()> {
    let n = server.intersections();
    let cfg = server.config.realtime.clone();
    let step_wall = Duration::from_secs_f64(server.world_interval() / cfg.speed);
    let mut caches: Vec<Option<(Detections, Envelope)>> = vec![None; n];
    let start = Instant::now();
    let t0 = server.world.time();
    server.signals.start_realtime(t0);
    server.start_event_clock();
    while server.world.step_count() < server.config.steps {
        let s = server.world.step_count();
        let now = server.world.time();
        for ((role, id), present) in server.presence_changes() {
            let i = id as usize;
            if role == Role::Controller && i < n && !present {
                server.signals.controller_presence(i, s, false);
            }
        }
        while let Some(Ok(Some(sample))) = server.commands.as_ref().map(|c| c.try_recv()) {
            let key = sample.key_expr().as_str().to_owned();
            let Some((id, Stream::Command)) = server.topics.parse_intersection(&key) else {
                continue;
            };
            let i = id.index();
            if i >= n {
                continue;
            }
            let bytes = sample.payload().to_bytes();
            let present = server.controller_present(i);
            let world = &mut server.world;
            match fuzzylight_proto::decode(&bytes) {
                Ok(Envelope::Plain(Message::PhaseRequest(r))) => {
                    server
                        .signals
                        .command(world, i, Command::Plain(&r), now, present);
                }
                Ok(Envelope::Sealed(sealed)) => {
                    server
                        .signals
                        .command(world, i, Command::Sealed(&sealed), now, present);
                }
                Ok(_) => server.undecodable("command", &"not a phase request"),
                Err(e) => server.undecodable("command", &e),
            }
        }
        while let Ok(Some(sample)) = server.acks.try_recv() {
            if let Some(a) = server.answer_of(&sample) {
                server.signals.note_controller(
                    a.intersection.index(),
                    s,
                    a.fallback,
                    (a.fallbacks, a.fallback_decisions, a.rejected),
                );
            }
        }
        server.signals.check_silence(s, now);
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
        server.signals.run_local_plans(&mut server.world);
        server.publish_signal_events();
        server.step_world().await?;
        server.progress();
        let due = start + step_wall.mul_f64((s + 1) as f64);
        tokio::select! {
            _ = tokio::time::sleep_until(due.into()) => {}
            _ = shutdown.wait() => return Ok(()),
        }
    }
    Ok(())
}
