//! `fuzzylight bench`: one episode in one process, printed as a table or one JSON object,
//! optionally recorded.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use fuzzylight_channel_sim::NoiseModel;
use fuzzylight_controller_node::BaselineKind;
use fuzzylight_controller_node::duration::Inference;
use fuzzylight_controller_node::recovery::Method as RecoveryMethod;
use fuzzylight_harness::event_log::EventLogTap;
use fuzzylight_harness::experiment::{
    EpisodeConfig, EpisodeResult, EpisodeTap, Learning, NamedStrategy, SignalControl,
    decision_steps_for, run_episode_tapped, run_roadnet_plan_tapped,
};
use fuzzylight_harness::recording::{AgentSource, BenchRecorder, RecordedSetup, agent_for};
use fuzzylight_harness::spat::SpatTap;
use fuzzylight_sim_world::Scenario;
use fuzzylight_sim_world::event_log::EventLogConfig;

use super::args::{
    DecoderArgs, LinkArgs, ScenarioArgs, finish_replay, noise_config, signal_control, start_replay,
    viewer_replay_files,
};

/// `fuzzylight bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// The scenario.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// What sets the signals: `roadnet-plan` (the roadnet's own `lightphases` with their
    /// `time`, as CityFlow with `rlTrafficLight: false`), a baseline or FuzzyLight (or one of
    /// its ablations). Default: max-pressure, or roadnet-plan for a CityFlow config with
    /// `rlTrafficLight: false`.
    #[arg(long, value_enum)]
    pub controller: Option<SignalControl>,
    /// Simulation steps (seconds at the 1 s interval; the 15 s decision grid is rounded to
    /// whole steps of another interval).
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// World seed (CityFlow's mt19937 seed; default: the CityFlow config's, else 0).
    #[arg(long)]
    pub seed: Option<u32>,
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Noise on the link: `none`, `gaussian:S` or `uniform:S` (S = 1 is the paper's max scale).
    /// FuzzyLight's y gets scale S·1; a baseline's features get σ_b = S · --feature-sigma.
    #[arg(long, default_value = "none")]
    pub noise: NoiseModel,
    /// σ_b per unit of noise scale on the baselines' features (METHOD.md: 7).
    #[arg(long, default_value_t = 7.0)]
    pub feature_sigma: f64,
    /// Seed of the link noise draws.
    #[arg(long, default_value_t = 0)]
    pub noise_seed: u64,
    /// A trained FuzzyLight checkpoint directory (from `fuzzylight train`); FuzzyLight
    /// controllers without one run an untrained agent initialised from --seed.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Recovery decoder of FuzzyLight: fista (default), bpdn (clarabel), least-squares.
    #[arg(long, value_enum)]
    pub recovery: Option<RecoveryMethod>,
    /// The decoder beyond its column method: the queue prior and the fusion.
    #[command(flatten)]
    pub decoder: DecoderArgs,
    /// How FuzzyLight's actor infers its greens: plain (the default: a plain-Rust forward pass
    /// over the candle weights; the same greens, ~20× less CPU) or candle (the training path).
    #[arg(long, value_enum)]
    pub inference: Option<Inference>,
    /// Link faults of the channel.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Record the episode (detections, messages as received, statuses, decisions) to FILE.
    #[arg(long, value_name = "FILE", conflicts_with = "key_dir")]
    pub record: Option<PathBuf>,
    /// Pre-shared keys (`fuzzylight keygen --out DIR`), one per intersection: sensors, channel
    /// and controllers seal and check every message, and A's seed comes from the key (the
    /// in-process twin of a keyed deployment).
    #[arg(long)]
    pub key_dir: Option<PathBuf>,
    /// Write every signal's hi-res event log (UDOT ATSPM's CSV: Indiana codes, the project's
    /// own from 240; docs/EVENT_LOG.md) to FILE, with FILE.phases.csv and FILE.detectors.csv
    /// beside it.
    #[arg(long, value_name = "FILE")]
    pub event_log: Option<PathBuf>,
    /// The event log's time of step 0 (UTC); also the SPaT's (`--spat`).
    #[arg(long, value_name = "TIME", default_value = "2026-01-01T00:00:00", value_parser = parse_start)]
    pub event_log_start: i64,
    /// Write every signal's SAE J2735 SPaT (JSON, one message per signal and step, one per
    /// line; docs/SPAT.md) to FILE: what the world node publishes on `…/i/<id>/spat`.
    #[arg(long, value_name = "FILE")]
    pub spat: Option<PathBuf>,
    /// Write the episode's replay for CityFlow's web viewer into DIR: `roadnetLog.json` (the
    /// roadnet drawing) and `replay.txt` (one line per step), as CityFlow writes them with
    /// `saveReplay: true` (docs/VIEWER_REPLAY.md); over a CityFlow config's own replay files.
    #[arg(long, value_name = "DIR")]
    pub viewer_replay: Option<PathBuf>,
}

/// `--event-log-start`: `YYYY-MM-DDTHH:MM:SS[.mmm]` in milliseconds since the epoch.
pub fn parse_start(s: &str) -> Result<i64, String> {
    fuzzylight_sim_world::event_log::parse_timestamp(s)
}

/// The taps of a bench episode: the recorder, the event log and the SPaT, each if asked for.
struct BenchTaps {
    recorder: Option<BenchRecorder>,
    events: Option<EventLogTap>,
    spat: Option<SpatTap>,
}

impl EpisodeTap for BenchTaps {
    fn start(
        &mut self,
        layouts: &[fuzzylight_proto::SensorLayout],
        handshakes: &[fuzzylight_proto::HandshakeReply],
    ) -> Result<()> {
        match &mut self.recorder {
            Some(r) => r.start(layouts, handshakes),
            None => Ok(()),
        }
    }
    fn detections(
        &mut self,
        step: u64,
        now: fuzzylight_proto::Seconds,
        detections: &fuzzylight_proto::Detections,
    ) -> Result<()> {
        match &mut self.recorder {
            Some(r) => r.detections(step, now, detections),
            None => Ok(()),
        }
    }
    fn received(
        &mut self,
        step: u64,
        now: fuzzylight_proto::Seconds,
        message: &fuzzylight_proto::Envelope,
    ) -> Result<()> {
        match &mut self.recorder {
            Some(r) => r.received(step, now, message),
            None => Ok(()),
        }
    }
    fn inject(
        &mut self,
        step: u64,
        intersection: usize,
        delivered: &fuzzylight_proto::Envelope,
    ) -> Vec<fuzzylight_proto::Envelope> {
        match &mut self.recorder {
            Some(r) => r.inject(step, intersection, delivered),
            None => Vec::new(),
        }
    }
    fn decision(
        &mut self,
        step: u64,
        now: fuzzylight_proto::Seconds,
        status: &fuzzylight_proto::SignalStatus,
        request: Option<&fuzzylight_proto::PhaseRequest>,
        fallback: bool,
    ) -> Result<()> {
        match &mut self.recorder {
            Some(r) => r.decision(step, now, status, request, fallback),
            None => Ok(()),
        }
    }
    fn after_step(
        &mut self,
        world: &fuzzylight_sim_world::World,
        events: &[fuzzylight_sim_world::SignalEvent],
    ) -> Result<()> {
        if let Some(r) = &mut self.recorder {
            r.after_step(world, events)?;
        }
        match &mut self.events {
            Some(e) => e.after_step(world, events),
            None => Ok(()),
        }
    }
    fn signal_side(
        &mut self,
        world: &fuzzylight_sim_world::World,
        signals: &fuzzylight_sim_world::SignalSides,
    ) -> Result<()> {
        match &mut self.spat {
            Some(s) => s.signal_side(world, signals),
            None => Ok(()),
        }
    }
}

/// The event log `--event-log` asks for, of `world` from its current step.
fn event_log_tap(
    args: &BenchArgs,
    world: &fuzzylight_sim_world::World,
) -> Result<Option<EventLogTap>> {
    args.event_log
        .as_deref()
        .map(|path| {
            let config = EventLogConfig {
                start_ms: args.event_log_start,
                ..EventLogConfig::default()
            };
            EventLogTap::create(path, world, config)
        })
        .transpose()
}

/// Runs `fuzzylight bench`.
pub fn execute(args: &BenchArgs) -> Result<ExitCode> {
    let scenario = args.scenario.scenario()?;
    let seed = args.seed.unwrap_or(scenario.options().seed);
    let default = NamedStrategy::Baseline(BaselineKind::MaxPressure);
    let controller = match signal_control(&scenario, args.controller, default) {
        SignalControl::RoadnetPlan => return bench_roadnet_plan(args, &scenario, seed),
        SignalControl::Strategy(s) => s,
    };
    let mut world = scenario.load(scenario.controlled_options(seed))?;
    let viewer = viewer_replay_files(args.viewer_replay.as_deref(), &scenario)?;
    start_replay(viewer.as_ref(), &mut world)?;
    let mut config = EpisodeConfig {
        steps: args.steps,
        decision_steps: decision_steps_for(world.interval()),
        ..EpisodeConfig::default()
    };
    config.noise = noise_config(args.noise, args.feature_sigma, args.noise_seed)?;
    config.link = args.link.config()?;
    if let Some(dir) = &args.key_dir {
        config.keys = crate::keys::load(dir, world.signals().len() as u32)?;
    }
    if let Some(method) = args.recovery {
        config.fuzzy.recovery.method = method;
    }
    if let Some(on) = args.decoder.queue_prior() {
        config.fuzzy.recovery.queue_prior =
            on.then(fuzzylight_controller_node::recovery::QueuePrior::default);
    }
    if let Some(fuse) = args.decoder.fusion(config.fuzzy.recovery.fuse)? {
        config.fuzzy.recovery.fuse = fuse;
    }
    let (model, mut model_json) = model_for(&scenario, &controller, args.model.as_deref())?;
    let mut agent = agent_for(&controller, model.as_deref(), u64::from(seed))?;
    if let Some((agent, _)) = agent.as_mut() {
        agent.set_inference(args.inference.unwrap_or_default());
    }
    if let (Some((agent, _)), Some(obj)) = (agent.as_ref(), model_json.as_object_mut()) {
        obj.insert("inference".into(), agent.inference().name().into());
    }
    let recorder = args.record.as_deref().map(|path| {
        let source = agent
            .as_ref()
            .map_or(AgentSource::None, |(_, source)| source.clone());
        let mut setup = RecordedSetup::of_episode(&controller, seed, &config, source);
        if let Some((agent, _)) = agent.as_ref() {
            setup.inference = agent.inference();
        }
        BenchRecorder::new(path, setup, &scenario.name(), args.steps)
    });
    let learning = agent.as_mut().map(|(agent, _)| Learning {
        agent,
        explore_seed: None,
        learn: false,
    });
    let spat = args
        .spat
        .as_deref()
        .map(|path| {
            let config = fuzzylight_sim_world::spat::SpatConfig {
                start_ms: args.event_log_start,
                ..Default::default()
            };
            SpatTap::create(path, &world, config)
        })
        .transpose()?;
    let mut taps = BenchTaps {
        recorder,
        events: event_log_tap(args, &world)?,
        spat,
    };
    let tapped = taps.recorder.is_some() || taps.events.is_some() || taps.spat.is_some();
    let result = run_episode_tapped(
        &mut world,
        &scenario.name(),
        seed,
        &controller,
        &config,
        learning,
        tapped.then_some(&mut taps as &mut dyn EpisodeTap),
    )?;
    if let Some(events) = taps.events {
        events.finish(&world)?;
    }
    if let Some(spat) = taps.spat {
        spat.finish()?;
    }
    if let (Some(recorder), Some(path)) = (taps.recorder, &args.record) {
        let records = recorder.finish()?;
        eprintln!("recorded {records} records to {}", path.display());
    }
    finish_replay(viewer.as_ref(), &mut world)?;
    if !args.json
        && let Some(note) = model_json.get("note").and_then(serde_json::Value::as_str)
    {
        eprintln!("model: {note}");
    }
    print_result_with(args.json, result, Some(model_json))
}

/// The checkpoint a FuzzyLight bench loads, and what the JSON report says of it (`model`):
/// `--model DIR`; else the shipped checkpoint of this dataset (roadnet and flow by their
/// decompressed SHA-256) for exactly this method; else an untrained agent, saying so.
fn model_for(
    scenario: &fuzzylight_sim_world::Scenario,
    controller: &NamedStrategy,
    model: Option<&std::path::Path>,
) -> Result<(Option<std::path::PathBuf>, serde_json::Value)> {
    use serde_json::json;
    if !controller.needs_agent() {
        return Ok((None, serde_json::Value::Null));
    }
    if let Some(dir) = model {
        return Ok((
            Some(dir.to_owned()),
            json!({"source": "path", "dir": dir.display().to_string()}),
        ));
    }
    match crate::models::dataset_model(scenario, controller.name())? {
        Some(shipped) => {
            let dir = crate::models::materialise(shipped)?;
            Ok((
                Some(dir.clone()),
                json!({"source": "shipped", "name": shipped.name, "dir": dir.display().to_string()}),
            ))
        }
        None => Ok((
            None,
            json!({
                "source": "untrained",
                "note": format!(
                    "no shipped checkpoint of {} for this roadnet and flow: an untrained agent \
                     (initialised from --seed) decides the greens; pass --model DIR",
                    controller.name()
                ),
            }),
        )),
    }
}

/// `bench` under the roadnet's own plan: the world alone, nothing on the link.
fn bench_roadnet_plan(args: &BenchArgs, scenario: &Scenario, seed: u32) -> Result<ExitCode> {
    let unused = [
        (args.record.is_some(), "--record"),
        (args.key_dir.is_some(), "--key-dir"),
        (args.model.is_some(), "--model"),
        (args.recovery.is_some(), "--recovery"),
        (args.inference.is_some(), "--inference"),
        (args.decoder.queue_prior.is_some(), "--queue-prior"),
        (args.decoder.fuse.is_some(), "--fuse"),
        (args.spat.is_some(), "--spat"),
    ];
    if let Some((_, flag)) = unused.iter().find(|(given, _)| *given) {
        anyhow::bail!(
            "{flag}: under the roadnet's own plan no sensor or controller runs (choose a \
             --controller to use it)"
        );
    }
    let mut world = scenario.load(scenario.roadnet_plan_options(seed))?;
    let viewer = viewer_replay_files(args.viewer_replay.as_deref(), scenario)?;
    start_replay(viewer.as_ref(), &mut world)?;
    let mut events = event_log_tap(args, &world)?;
    let result = run_roadnet_plan_tapped(
        &mut world,
        &scenario.name(),
        seed,
        args.steps,
        events.as_mut().map(|e| e as &mut dyn EpisodeTap),
    )?;
    if let Some(events) = events {
        events.finish(&world)?;
    }
    finish_replay(viewer.as_ref(), &mut world)?;
    print_result(args.json, result)
}

fn print_result(json: bool, result: EpisodeResult) -> Result<ExitCode> {
    print_result_with(json, result, None)
}

/// Prints the result; with JSON, `model` (when given) is added as the report's `model` key.
fn print_result_with(
    json: bool,
    result: EpisodeResult,
    model: Option<serde_json::Value>,
) -> Result<ExitCode> {
    if json {
        let mut value = serde_json::to_value(&result)?;
        if let (Some(model), Some(object)) = (model, value.as_object_mut()) {
            object.insert("model".into(), model);
        }
        println!("{}", serde_json::to_string(&value)?);
    } else {
        print_table(&[result]);
    }
    Ok(ExitCode::SUCCESS)
}

/// Prints results as a readable table.
pub fn print_table(results: &[EpisodeResult]) {
    println!(
        "{:<16} {:<20} {:>9} {:>10} {:>10} {:>8} {:>7} {:>7} {:>6} {:>8}",
        "scenario",
        "controller",
        "log ATT",
        "engine ATT",
        "throughput",
        "vehicles",
        "stops",
        "queue",
        "viol.",
        "wall s"
    );
    for r in results {
        println!(
            "{:<16} {:<20} {:>9.2} {:>10.2} {:>10} {:>8} {:>7.2} {:>7.2} {:>6} {:>8.3}",
            r.scenario,
            r.controller,
            r.metrics.log_att,
            r.metrics.engine_att,
            r.metrics.throughput,
            r.metrics.vehicles,
            r.metrics.stops_per_vehicle,
            r.metrics.mean_queue,
            r.metrics.clearance_violations,
            r.wall_seconds
        );
    }
}
