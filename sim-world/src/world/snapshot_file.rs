//! The archive file (`Archive.dump` / `Engine.load_from_file` in the Python package): a
//! [`Snapshot`]'s running state — the engine (vehicles, flows, signals' phases, the random
//! stream), the signal state machines, the clearance monitor and the log-ATT records — in a
//! binary file. The static map is not in it: a file loads into a world of the same roadnet and
//! flows, which the reader checks.
//!
//! Layout: the line `FUZZYLIGHT-ARCHIVE 1\n`, the state in postcard, and the CRC-32 of the
//! state (4 bytes, little-endian). Reading checks the magic line, the checksum, that the
//! state decodes whole, and that every table fits the world loaded from the same config and
//! every index in it exists (`Engine::check_restored`), so a damaged or foreign file is an
//! error naming what is wrong, never a panic in a later step.

use serde::{Deserialize, Serialize};

use crate::api::Snapshot;
use crate::engine::Engine;
use crate::error::{LoadError, LoadErrorKind};
use crate::metrics::LogTracker;
use crate::signal::{Monitor, SignalMachine};

/// The file's first line.
pub const MAGIC: &[u8] = b"FUZZYLIGHT-ARCHIVE 1\n";

/// Largest archive read, in bytes (1 GiB).
pub const MAX_ARCHIVE_BYTES: u64 = 1 << 30;

#[derive(Serialize)]
struct StateRef<'a> {
    engine: &'a Engine,
    machines: &'a [SignalMachine],
    monitor: &'a Monitor,
    log: &'a LogTracker,
}

#[derive(Deserialize)]
struct State {
    engine: Engine,
    machines: Vec<SignalMachine>,
    monitor: Monitor,
    log: LogTracker,
}

/// The file's bytes for `snapshot`.
pub fn encode(snapshot: &Snapshot) -> Vec<u8> {
    let w = snapshot.world();
    let state = StateRef {
        engine: &w.engine,
        machines: &w.machines,
        monitor: &w.monitor,
        log: &w.log,
    };
    let body = postcard::to_stdvec(&state).expect("serialising to memory does not fail");
    let mut out = Vec::with_capacity(MAGIC.len() + body.len() + 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out
}

/// Reads an archive file `bytes` (named `file` in errors) into a snapshot of `initial`'s world
/// (the world as loaded from the same config).
pub fn decode(bytes: &[u8], initial: &Snapshot, file: &str) -> Result<Snapshot, LoadError> {
    let fail = |why: String| LoadError::new(file, "", LoadErrorKind::Invalid(why));
    let body = bytes
        .strip_prefix(MAGIC)
        .ok_or_else(|| fail("not a fuzzylight archive (no FUZZYLIGHT-ARCHIVE 1 line)".into()))?;
    if body.len() < 4 {
        return Err(fail("truncated: no checksum".into()));
    }
    let (body, crc) = body.split_at(body.len() - 4);
    let crc = u32::from_le_bytes(crc.try_into().expect("4 bytes"));
    if crc32fast::hash(body) != crc {
        return Err(fail("damaged: the checksum does not match".into()));
    }
    let (state, rest): (State, &[u8]) =
        postcard::take_from_bytes(body).map_err(|e| fail(format!("cannot decode: {e}")))?;
    if !rest.is_empty() {
        return Err(fail(format!("{} bytes after the state", rest.len())));
    }
    let base = initial.world();
    let wrong = |what: &str| {
        fail(format!(
            "it does not fit this engine (made from another roadnet or flows, or damaged): {what}"
        ))
    };
    state
        .engine
        .check_restored(&base.net, &base.engine)
        .map_err(|e| wrong(&e))?;
    let machines_fit = state.machines.len() == base.machines.len()
        && state.machines.iter().zip(&base.machines).all(|(m, b)| {
            m.num_phases == b.num_phases
                && m.plan == b.plan
                && (m.num_phases == 0
                    || (m.state.current_green < m.num_phases && m.state.requested < m.num_phases))
        });
    if !machines_fit {
        return Err(wrong("its signal state machines differ"));
    }
    if !state.monitor.fits(&base.monitor) {
        return Err(wrong("its clearance monitor differs"));
    }
    state
        .log
        .check_restored(&base.log, state.engine.vehicles.len())
        .map_err(|e| wrong(&e))?;
    let mut world = base.clone_state();
    world.engine = state.engine;
    world.machines = state.machines;
    world.monitor = state.monitor;
    world.log = state.log;
    Ok(Snapshot::new(world))
}

/// Reads the archive file at `path` (bounded by [`MAX_ARCHIVE_BYTES`]) into a snapshot of
/// `initial`'s world.
pub fn read(path: &std::path::Path, initial: &Snapshot) -> Result<Snapshot, LoadError> {
    use std::io::Read;
    let name = path.display().to_string();
    let io = |e| LoadError::new(&name, "", LoadErrorKind::Io(e));
    let file = fuzzylight_proto::input::open_regular(path, MAX_ARCHIVE_BYTES).map_err(io)?;
    let mut bytes = Vec::new();
    file.take(MAX_ARCHIVE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > MAX_ARCHIVE_BYTES {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("more than the {MAX_ARCHIVE_BYTES} bytes an archive may have"),
        )));
    }
    decode(&bytes, initial, &name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::World;
    use crate::source::Scenario;
    use crate::world::WorldOptions;

    fn world() -> World {
        world_with(false)
    }

    fn world_with(lane_change: bool) -> World {
        let options = WorldOptions {
            lane_change,
            ..WorldOptions::default()
        };
        let mut w = Scenario::CITY1.load(options).unwrap();
        w.cityflow_signals();
        for k in 0..w.signalised() {
            w.set_raw_phase(k, 1);
        }
        w
    }

    /// Re-seals a changed body with a matching checksum, so that decoding gets past it.
    fn seal(body: &[u8]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(body);
        out.extend_from_slice(&crc32fast::hash(body).to_le_bytes());
        out
    }

    #[test]
    fn an_archive_round_trips_and_continues_identically() {
        let mut w = world();
        let initial = w.snapshot();
        for _ in 0..400 {
            w.step();
        }
        let bytes = encode(&w.snapshot());
        let back = decode(&bytes, &initial, "a").unwrap();
        let mut v = world();
        v.load(&back);
        assert_eq!(v.state_hash(), w.state_hash());
        for _ in 0..400 {
            w.step();
            v.step();
        }
        assert_eq!(v.state_hash(), w.state_hash());
        assert_eq!(v.metrics(), w.metrics());
    }

    /// Damaged bodies that still carry a valid checksum (the checksum stops accidents, not
    /// an adversary): every one decodes to an error or to a world that steps without a panic.
    #[test]
    fn a_resealed_damaged_archive_is_an_error_or_a_world_that_steps() {
        damaged_archives(false, 400, 9);
        damaged_archives(true, 200, 10);
    }

    fn damaged_archives(lane_change: bool, trials: usize, seed: u32) {
        let world = || world_with(lane_change);
        let mut w = world();
        let initial = w.snapshot();
        for _ in 0..300 {
            w.step();
        }
        let good = encode(&w.snapshot());
        let body = &good[MAGIC.len()..good.len() - 4];
        let mut rng = crate::engine::Rng::new(seed);
        let (mut errors, mut loaded) = (0, 0);
        for trial in 0..trials {
            let mut b = body.to_vec();
            let flips = 1 + (rng.next_u32() % 4) as usize;
            for _ in 0..flips {
                let at = rng.next_u32() as usize % b.len();
                let bit = rng.next_u32() % 8;
                b[at] ^= 1 << bit;
            }
            if trial % 10 == 0 {
                b.truncate(rng.next_u32() as usize % b.len());
            }
            match decode(&seal(&b), &initial, "damaged") {
                Err(_) => errors += 1,
                Ok(s) => {
                    let mut v = world();
                    v.load(&s);
                    for _ in 0..20 {
                        v.step();
                    }
                    loaded += 1;
                }
            }
        }
        assert!(
            errors > 0 && errors + loaded == trials,
            "{errors} errors, {loaded} loaded"
        );
    }
}
