//! `bench --spat FILE`: every signal's SAE J2735 SPaT of an in-process episode, one JSON
//! object per line (each signal's message of each step, in step and then signal order), as an
//! [`EpisodeTap`] that derives them ([`fuzzylight_sim_world::spat`]) and writes the file.
//! The world node publishes the same messages on `…/i/<id>/spat` (`docs/SPAT.md`).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use fuzzylight_sim_world::spat::{SpatConfig, SpatFeed};
use fuzzylight_sim_world::{SignalSides, World};

use crate::experiment::EpisodeTap;

/// Writes an episode's SPaT messages.
pub struct SpatTap {
    feed: SpatFeed,
    out: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
    line: Vec<u8>,
}

impl SpatTap {
    /// The SPaT of `world`'s signals to `path` (created or truncated).
    pub fn create(path: &Path, world: &World, config: SpatConfig) -> Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("--spat: creating {}", path.display()))?;
        Ok(Self {
            feed: SpatFeed::new(world, config),
            out: std::io::BufWriter::new(file),
            path: path.to_owned(),
            line: Vec::new(),
        })
    }

    /// Flushes and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.out
            .flush()
            .with_context(|| format!("--spat: writing {}", self.path.display()))
    }
}

impl EpisodeTap for SpatTap {
    fn signal_side(&mut self, world: &World, signals: &SignalSides) -> Result<()> {
        for message in self.feed.messages(world, signals) {
            self.line.clear();
            serde_json::to_writer(&mut self.line, &message).context("--spat: serialising")?;
            self.line.push(b'\n');
            self.out
                .write_all(&self.line)
                .with_context(|| format!("--spat: writing {}", self.path.display()))?;
        }
        Ok(())
    }
}
