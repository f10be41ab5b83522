//! The harness in one process (one test binary; each module a concern): FuzzyLight end to end
//! and its training, the baselines against the CityFlow reference table, authenticated links
//! under attack, and the replay of damaged recordings.

mod fuzzylight;
mod recording;
mod reference;
mod security;
mod util;
