//! `bench --event-log FILE`: the hi-res event log of an in-process episode, as an
//! [`EpisodeTap`] that derives it ([`fuzzylight_sim_world::event_log`]) and writes the file
//! ([`fuzzylight_sim_world::files::EventLogWriter`], never rotated: one episode, one file).

use std::path::Path;

use anyhow::{Context, Result};
use fuzzylight_sim_world::event_log::{EventLog, EventLogConfig};
use fuzzylight_sim_world::files::EventLogWriter;
use fuzzylight_sim_world::{SignalEvent, World};

use crate::experiment::EpisodeTap;

/// Writes an episode's event log.
pub struct EventLogTap {
    log: EventLog,
    writer: EventLogWriter,
}

impl EventLogTap {
    /// A log of `world` (at its current step) to `path`, with its maps beside it.
    pub fn create(path: &Path, world: &World, config: EventLogConfig) -> Result<Self> {
        let log = EventLog::new(world, config);
        let writer = EventLogWriter::create(path, &log, world, 0, 1)
            .map_err(anyhow::Error::msg)
            .context("--event-log")?;
        Ok(Self { log, writer })
    }

    /// Writes what is left at the end of the episode and closes the file.
    pub fn finish(mut self, world: &World) -> Result<()> {
        let rest = self.log.finish(world);
        self.writer
            .write(&self.log, &rest)
            .and_then(|()| self.writer.finish())
            .map_err(anyhow::Error::msg)
            .context("--event-log")
    }
}

impl EpisodeTap for EventLogTap {
    fn after_step(&mut self, world: &World, events: &[SignalEvent]) -> Result<()> {
        self.log.signal_events(events);
        self.log.after_step(world);
        let ready = self.log.take_ready(world);
        self.writer
            .write(&self.log, &ready)
            .map_err(anyhow::Error::msg)
            .context("--event-log")
    }
}
