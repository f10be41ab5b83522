//! How a deployment keeps time: the one type behind the world's, the channel's and the
//! controllers' `mode`, the world's ticks ([`crate::lockstep::WorldTick`]), the reports and
//! `fuzzylight run --mode`. Spelt `lockstep` / `realtime` in configuration files, on command
//! lines and in JSON reports.

use serde::{Deserialize, Serialize};

/// Lockstep or real time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeMode {
    /// The world steps only when every due controller has answered (or its deadline passed);
    /// controllers decide when the world's status for a due step arrives, and the channel
    /// announces each step it did not deliver. Bit for bit the in-process episode.
    #[default]
    Lockstep,
    /// The world runs at wall-clock speed × a factor; controllers act on their own timers and
    /// the channel delivers delayed messages on a clock.
    Realtime,
}

/// A name that is not a time mode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("time mode {0:?}: expected lockstep or realtime")]
pub struct UnknownTimeMode(pub String);

impl TimeMode {
    /// Both modes.
    pub const ALL: [TimeMode; 2] = [Self::Lockstep, Self::Realtime];

    /// The name (`lockstep`, `realtime`), as in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        }
    }
}

impl std::fmt::Display for TimeMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for TimeMode {
    type Err = UnknownTimeMode;

    fn from_str(s: &str) -> Result<Self, UnknownTimeMode> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownTimeMode(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_match_serde() {
        for m in TimeMode::ALL {
            assert_eq!(m.to_string().parse::<TimeMode>(), Ok(m));
            // serde's spelling is the name.
            let v: TimeMode =
                serde::de::Deserialize::deserialize(serde::de::value::StrDeserializer::<
                    serde::de::value::Error,
                >::new(m.name()))
                .unwrap();
            assert_eq!(v, m);
        }
        assert_eq!(
            "real-time".parse::<TimeMode>(),
            Err(UnknownTimeMode("real-time".into()))
        );
        assert_eq!(TimeMode::default(), TimeMode::Lockstep);
    }

    #[test]
    fn the_wire_keeps_the_variant_order() {
        // WorldTick carries the mode as postcard's variant index: lockstep 0, realtime 1.
        assert_eq!(postcard::to_allocvec(&TimeMode::Lockstep).unwrap(), vec![0]);
        assert_eq!(postcard::to_allocvec(&TimeMode::Realtime).unwrap(), vec![1]);
    }
}
