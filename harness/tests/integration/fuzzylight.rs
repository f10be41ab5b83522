//! FuzzyLight end to end in one process: the pipeline (sensor → noisy link → recovery → phase
//! rule → DDPG duration), the ablations, the training protocol and its checkpoint.

use fuzzylight_channel_sim::NoiseModel;
use fuzzylight_controller_node::duration::{Agent, DdpgConfig};
use fuzzylight_controller_node::fuzzylight::Variant;
use fuzzylight_harness::experiment::{
    EpisodeConfig, EpisodeResult, Learning, NamedStrategy, run_episode_with,
};
use fuzzylight_harness::train::{Progress, TrainOptions, train};
use fuzzylight_sim_world::{Scenario, WorldOptions};

fn episode(variant: Variant, noise: NoiseModel, steps: u64, agent: &mut Agent) -> EpisodeResult {
    let mut world = Scenario::CITY1.load(WorldOptions::default()).unwrap();
    let mut config = EpisodeConfig {
        steps,
        ..EpisodeConfig::default()
    };
    config.noise.model = noise;
    let learning = Learning {
        agent,
        explore_seed: None,
        learn: false,
    };
    let mut r = run_episode_with(
        &mut world,
        "city1",
        0,
        &NamedStrategy::FuzzyLight(variant),
        &config,
        Some(learning),
    )
    .unwrap();
    r.wall_seconds = 0.0;
    r
}

#[test]
fn every_variant_runs_safely_and_deterministically() {
    let noise = NoiseModel::Gaussian { scale: 1.0 };
    for variant in Variant::ALL {
        let config = DdpgConfig {
            no_attention: variant == Variant::NoAttention,
            ..DdpgConfig::default()
        };
        let mut a = Agent::new(config.clone(), 7).unwrap();
        let mut b = Agent::new(config, 7).unwrap();
        let (ra, rb) = (
            episode(variant, noise, 900, &mut a),
            episode(variant, noise, 900, &mut b),
        );
        // (Debug, not PartialEq: mean_green is NaN for the variant without durations.)
        assert_eq!(
            format!("{ra:?}"),
            format!("{rb:?}"),
            "{variant:?} is not deterministic"
        );
        assert_eq!(ra.metrics.clearance_violations, 0, "{variant:?}");
        assert!(
            ra.metrics.throughput > 0 && ra.decisions > 0,
            "{variant:?}: {ra:?}"
        );
        assert_eq!(ra.rejected_messages, 0, "{variant:?}");
        if variant.learns() {
            // event-driven greens inside the safe bounds
            assert!(
                ra.mean_green >= 5.0 && ra.mean_green <= 40.0,
                "{variant:?}: {}",
                ra.mean_green
            );
        } else {
            assert!(ra.mean_green.is_nan());
        }
    }
}

#[test]
fn fuzzylight_beats_max_pressure_under_noise_on_the_default_scenario() {
    // The paper's claim in miniature: with Gaussian noise of scale 1 on what crosses the link,
    // the phase rule on recovered X (even with an untrained duration agent) does better than
    // MaxPressure on equally noisy features.
    let noise = NoiseModel::Gaussian { scale: 1.0 };
    let mut agent = Agent::new(DdpgConfig::default(), 0).unwrap();
    let fuzzy = episode(Variant::Full, noise, 3600, &mut agent);
    let mut world = Scenario::CITY1.load(WorldOptions::default()).unwrap();
    let mut config = EpisodeConfig::default();
    config.noise.model = noise;
    let mp = fuzzylight_harness::experiment::run_episode(
        &mut world,
        "city1",
        0,
        &NamedStrategy::Baseline(fuzzylight_controller_node::BaselineKind::MaxPressure),
        &config,
    )
    .unwrap();
    eprintln!(
        "fuzzylight {:.2} / max-pressure {:.2} (log ATT, gaussian:1)",
        fuzzy.metrics.log_att, mp.metrics.log_att
    );
    assert!(
        fuzzy.metrics.log_att < mp.metrics.log_att,
        "fuzzylight {} vs max-pressure {}",
        fuzzy.metrics.log_att,
        mp.metrics.log_att
    );
}

#[test]
fn training_writes_checkpoint_csv_and_curve_and_resumes() {
    let out = std::env::temp_dir().join(format!("fuzzylight-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut episode = EpisodeConfig {
        steps: 600,
        ..EpisodeConfig::default()
    };
    episode.noise.model = NoiseModel::Gaussian { scale: 1.0 };
    let opts = TrainOptions {
        scenario: Scenario::CITY1,
        ddpg: Variant::Full.training_config(),
        rounds: 2,
        variant: Variant::Full,
        eval_noise: Some(episode.noise),
        episode,
        keep_last: 1,
        seed: 3,
        resume: None,
        out: out.clone(),
        progress: Progress::Quiet,
    };
    let records = train(&opts).unwrap();
    assert_eq!(records.len(), 2);
    assert!(records.iter().all(|r| r.transitions > 20), "{records:?}");
    assert!(
        records[0].critic_loss.is_finite(),
        "a batch was available, so the pass trained"
    );
    for file in [
        "rounds.csv",
        "training_curve.png",
        "meta.json",
        "actor.safetensors",
        "critic.safetensors",
        "round-2/meta.json",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    assert!(!out.join("round-1").exists(), "only the last round is kept");
    let csv = std::fs::read_to_string(out.join("rounds.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    // The checkpoint reproduces the last evaluation episodes exactly, noisy and noise-free.
    let (mut agent, meta) = Agent::load(&out).unwrap();
    assert_eq!(meta.rounds_trained, 2);
    let mut clean = opts.episode.clone();
    clean.noise = Default::default();
    for (config, want) in [
        (&opts.episode, records[1].noisy_eval_att),
        (&clean, records[1].eval_att),
    ] {
        let mut world = Scenario::CITY1.load(WorldOptions::default()).unwrap();
        let learning = Learning {
            agent: &mut agent,
            explore_seed: None,
            learn: false,
        };
        let r = run_episode_with(
            &mut world,
            "city1",
            3,
            &NamedStrategy::FuzzyLight(Variant::Full),
            config,
            Some(learning),
        )
        .unwrap();
        assert_eq!(r.metrics.log_att, want);
    }
    assert_ne!(records[1].eval_att, records[1].noisy_eval_att);
    // Resuming continues the round count.
    let resumed = train(&TrainOptions {
        rounds: 1,
        resume: Some(out.clone()),
        ..opts
    })
    .unwrap();
    assert_eq!(resumed[0].round, 3);
}

/// The measurements each controller receives and the steps it decides at.
#[derive(Default)]
struct Rounds {
    received: std::collections::BTreeMap<u32, Vec<u64>>,
    decided: std::collections::BTreeMap<u32, Vec<u64>>,
}

impl fuzzylight_harness::experiment::EpisodeTap for Rounds {
    fn received(
        &mut self,
        _step: u64,
        _now: fuzzylight_proto::Seconds,
        message: &fuzzylight_proto::Envelope,
    ) -> anyhow::Result<()> {
        if message.stream() == fuzzylight_proto::StreamKind::Measurement {
            let (id, seq) = message.claims();
            self.received.entry(id.0).or_default().push(seq);
        }
        Ok(())
    }

    fn decision(
        &mut self,
        step: u64,
        _now: fuzzylight_proto::Seconds,
        status: &fuzzylight_proto::SignalStatus,
        _request: Option<&fuzzylight_proto::PhaseRequest>,
        _fallback: bool,
    ) -> anyhow::Result<()> {
        let id = status.header.intersection.0;
        self.decided.entry(id).or_default().push(step);
        Ok(())
    }
}

fn fused_episode(steps: u32, agent: &mut Agent) -> (EpisodeResult, Rounds) {
    let mut world = Scenario::CITY1.load(WorldOptions::default()).unwrap();
    let mut config = EpisodeConfig {
        steps: 600,
        ..EpisodeConfig::default()
    };
    config.noise.model = NoiseModel::Gaussian { scale: 3.0 };
    config.fuzzy.recovery.fuse = fuzzylight_controller_node::recovery::Fusion::window(steps, 0.9);
    let learning = Learning {
        agent,
        explore_seed: None,
        learn: false,
    };
    let mut rounds = Rounds::default();
    let mut r = fuzzylight_harness::experiment::run_episode_tapped(
        &mut world,
        "city1",
        0,
        &NamedStrategy::FuzzyLight(Variant::Full),
        &config,
        Some(learning),
        Some(&mut rounds),
    )
    .unwrap();
    r.wall_seconds = 0.0;
    (r, rounds)
}

#[test]
fn a_fusing_controllers_round_carries_the_measurements_since_its_last() {
    let mut a = Agent::new(DdpgConfig::default(), 3).unwrap();
    let mut b = Agent::new(DdpgConfig::default(), 3).unwrap();
    let (single, single_rounds) = fused_episode(1, &mut a);
    let (fused, rounds) = fused_episode(8, &mut b);
    // Single-shot: one measurement per decision, of its own step.
    assert_eq!(single_rounds.received, single_rounds.decided);
    // Fused (no link faults): a round at step d after one at p carries the steps
    // max(p + 1, d − 7) ..= d, oldest first.
    let mut between = 0;
    for (id, decided) in &rounds.decided {
        let mut expected = Vec::new();
        let mut previous: Option<u64> = None;
        for &d in decided {
            let first = previous.map_or(0, |p| p + 1).max(d.saturating_sub(7));
            expected.extend(first..=d);
            previous = Some(d);
        }
        between += expected.len() - decided.len();
        assert_eq!(rounds.received[id], expected, "intersection {id}");
    }
    assert!(between > 0);
    assert_eq!(fused.rejected_messages, 0);
    assert_eq!(fused.metrics.clearance_violations, 0);
    let mut c = Agent::new(DdpgConfig::default(), 3).unwrap();
    let (again, _) = fused_episode(8, &mut c);
    assert_eq!(format!("{fused:?}"), format!("{again:?}"));
    // Fusion changes what the decoder sees, so the episode differs from single-shot.
    assert_ne!(format!("{fused:?}"), format!("{single:?}"));
}
