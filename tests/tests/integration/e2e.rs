//! End-to-end tests across real processes: every node is a separate OS process talking zenoh
//! on 127.0.0.1 (and iceoryx2 between the world's detector feeds and the sensors), in a scope
//! and on a port of its own. Every wait has a deadline; nothing sleeps to synchronise.

use std::time::{Duration, Instant};

use fuzzylight_deploy::launcher::{ChildRole, Deployment, LaunchOptions, run_deployment};
use fuzzylight_harness::experiment::NamedStrategy;
use fuzzylight_sim_world::{Scenario, WorldOptions};

use crate::common::{
    assert_completed_safely, assert_same_metrics, cityflow_config, controller_mode, episode,
    in_process, key_dir, node, options, programs, scratch_dir, start_and_kill, stdout_of_success,
};

#[test]
fn lockstep_run_equals_the_in_process_run_bit_for_bit() {
    let steps = 600;
    let result = run_deployment(options(steps, "max-pressure")).expect("deployment");
    let d = &result.distributed;
    let (reference, hash) = in_process("max-pressure", &episode(steps, "none"));
    assert_completed_safely(d);
    assert_eq!(d.world.metrics.sim_steps, steps);
    assert_same_metrics(&d.world.metrics, &reference.metrics);
    assert_eq!(d.world.signals.decisions, reference.decisions);
    assert_eq!(
        d.world.metrics.state_hash, hash,
        "final world state differs"
    );
    assert_eq!(d.world.signals.missed_deadlines, 0);
    assert_eq!(
        d.world.signals.signal_fallbacks + d.world.signals.controller_fallbacks,
        0
    );
    assert_eq!(result.equal_to_in_process, Some(true));
}

#[test]
fn lockstep_run_through_a_noisy_channel_equals_the_in_process_run() {
    // Must-show 1: `fuzzylight run ... --noise gaussian:1.0` gives the log ATT of `fuzzylight
    // bench` with the same arguments (bench is `run_episode` with this noise config).
    let steps = 600;
    let mut o = options(steps, "max-pressure");
    o.noise = "gaussian:1.0".parse().unwrap();
    let result = run_deployment(o).expect("deployment");
    let (reference, hash) = in_process("max-pressure", &episode(steps, "gaussian:1.0"));
    let (noiseless, _) = in_process("max-pressure", &episode(steps, "none"));
    assert_ne!(
        reference.metrics.log_att, noiseless.metrics.log_att,
        "the noise must matter for this test to mean anything"
    );
    assert_same_metrics(&result.distributed.world.metrics, &reference.metrics);
    assert_eq!(result.distributed.world.metrics.state_hash, hash);
    assert_eq!(result.equal_to_in_process, Some(true));
}

#[test]
fn grouped_processes_give_the_same_run() {
    let steps = 300;
    let mut o = options(steps, "advanced-mp");
    o.group_size = 0; // one sensor process and one controller process for all intersections
    let result = run_deployment(o).expect("deployment");
    let (reference, hash) = in_process("advanced-mp", &episode(steps, "none"));
    assert_same_metrics(&result.distributed.world.metrics, &reference.metrics);
    assert_eq!(result.distributed.world.metrics.state_hash, hash);
}

#[test]
fn killed_sensor_falls_back_within_two_seconds_and_recovers_after_restart() {
    let mut o = options(3600, "max-pressure");
    o.min_step_ms = 4.0; // paced so the test can act mid-episode; results are unchanged by it
    let deadline = Instant::now() + Duration::from_secs(60);
    let victim = 1u32;
    let (mut d, sensor) = start_and_kill(o, deadline, 300, victim, ChildRole::Sensor);
    let lost = d
        .wait_line(deadline, |l| {
            l.event == "presence"
                && l.str("role") == Some("sensor")
                && l.u64("id") == Some(victim.into())
                && l.bool("present") == Some(false)
        })
        .unwrap();
    let fallback = d
        .wait_line(deadline, controller_mode(victim, true))
        .unwrap();
    let (lost_at, fell_back_at) = (lost.u64("step").unwrap(), fallback.u64("step").unwrap());
    assert!(
        fell_back_at >= lost_at && fell_back_at - lost_at <= 2,
        "fell back {} steps (s) after the loss",
        fell_back_at - lost_at
    );
    d.restart(sensor).unwrap();
    d.wait_line(deadline, controller_mode(victim, false))
        .expect("adaptive control after the sensor's restart");
    let report = d.finish(Duration::from_secs(120)).unwrap();
    assert_completed_safely(&report);
    assert!(
        report.world.signals.controller_fallbacks >= 1
            && report.world.signals.controller_fallback_decisions >= 1,
        "{report:?}"
    );
}

#[test]
fn killed_controller_leaves_its_signal_on_the_fixed_plan() {
    let mut o = options(1800, "max-pressure");
    o.min_step_ms = 4.0;
    let deadline = Instant::now() + Duration::from_secs(60);
    let victim = 2u32;
    let (mut d, _) = start_and_kill(o, deadline, 200, victim, ChildRole::Controller);
    let switched = d
        .wait_line(deadline, |l| {
            l.event == "signal_plan"
                && l.u64("intersection") == Some(victim.into())
                && l.bool("local") == Some(true)
        })
        .unwrap();
    assert_eq!(switched.str("reason"), Some("controller gone"));
    let report = d.finish(Duration::from_secs(120)).unwrap();
    // The run goes on without the controller.
    assert_completed_safely(&report);
    assert!(
        report.world.signals.signal_fallbacks >= 1
            && report.world.signals.signal_fallback_decisions >= 1,
        "{report:?}"
    );
}

#[test]
fn a_node_that_cannot_start_is_named_and_the_others_are_stopped() {
    let mut o = options(60, "max-pressure");
    o.programs.controller.exe = "/nonexistent/controller-node".into();
    o.programs.controller.args.clear();
    let err = Deployment::start(o).err().expect("must fail").to_string();
    assert!(
        err.contains("controller-node") && err.contains("failed to start"),
        "{err}"
    );
}

#[test]
fn a_node_with_a_bad_config_exits_2_naming_the_key() {
    // A bad key is refused naming it; a bad strategy on the command line (with the names it
    // takes) and in the config layers (naming the key).
    for (name, args, named) in [
        (
            "sensor-node",
            ["--set", "no_such_key=1"],
            &["no_such_key"][..],
        ),
        (
            "controller-node",
            ["--strategy", "nope"],
            &["'nope'", "max-pressure"],
        ),
        (
            "controller-node",
            ["--set", "strategy=\"nope\""],
            &["unknown strategy", "strategy"],
        ),
    ] {
        let out = node(name).args(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name} {args:?}: {stderr}");
        for n in named {
            assert!(stderr.contains(n), "{name} {args:?}: {stderr}");
        }
    }
}

/// A roadnet or flow the world cannot load is bad input: exit 2 (the units do not restart
/// on 2), naming the file.
#[test]
fn the_world_exits_2_naming_a_file_it_cannot_load() {
    let dir = crate::common::scratch_dir("world-bad-file");
    let (roadnet, flow) = fuzzylight_sim_world::scenario::city1_default();
    let (good_roadnet, truncated) = (dir.join("roadnet.json"), dir.join("truncated.json"));
    std::fs::write(&good_roadnet, roadnet).unwrap();
    std::fs::write(&truncated, &flow[..flow.len() / 2]).unwrap();
    for (r, f, named) in [
        (dir.join("missing.json"), truncated.clone(), "missing.json"),
        (good_roadnet.clone(), truncated.clone(), "truncated.json"),
    ] {
        let out = node("sim-world")
            .arg("--roadnet")
            .arg(&r)
            .arg("--flow")
            .arg(&f)
            .args(["--set", "zenoh.listen=[\"tcp/127.0.0.1:0\"]"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{named}: {stderr}");
        assert!(stderr.contains(named), "{named}: {stderr}");
    }
}

#[test]
fn print_config_shows_the_effective_layers() {
    let text = stdout_of_success(
        node("sim-world")
            .args(["--print-config", "--steps", "42"])
            .args(["--set", "lockstep.step_deadline_ms=7"])
            .env("FUZZYLIGHT_WORLD__SEED", "9"),
    );
    assert!(text.contains("steps = 42"), "{text}");
    assert!(text.contains("seed = 9"), "{text}");
    assert!(text.contains("step_deadline_ms = 7"), "{text}");
}

#[test]
fn a_mistyped_variable_prefix_is_warned_about_with_the_name_it_likely_meant() {
    // Issue 18: `FUZZYLIGHT_CONTROLER__STRATEGY` was ignored in silence.
    let out = node("controller-node")
        .args(["--print-config", "--log-json"])
        .env("FUZZYLIGHT_CONTROLER__STRATEGY", "fixed-time")
        .env("FUZZYLIGHT_CONTROLLER__STRATEGY", "max-pressure")
        .output()
        .unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let warnings: Vec<serde_json::Value> = stderr
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["fields"]["message"] == "unknown FUZZYLIGHT_ variable ignored")
        .collect();
    assert_eq!(warnings.len(), 1, "{stderr}");
    assert_eq!(warnings[0]["level"], "WARN");
    let fields = &warnings[0]["fields"];
    assert_eq!(
        fields["variable"], "FUZZYLIGHT_CONTROLER__STRATEGY",
        "{stderr}"
    );
    assert_eq!(
        fields["did_you_mean"], "FUZZYLIGHT_CONTROLLER__STRATEGY",
        "{stderr}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("max-pressure"), "{stdout}");
}

#[test]
fn realtime_run_completes_and_counts() {
    let mut o = options(20, "max-pressure");
    o.mode = fuzzylight_proto::TimeMode::Realtime;
    o.speed = 10.0;
    let d = Deployment::start(o).expect("deployment");
    let report = d.finish(Duration::from_secs(60)).unwrap();
    assert_completed_safely(&report);
    assert_eq!(report.world.mode, fuzzylight_proto::TimeMode::Realtime);
}

#[test]
fn fuzzylight_controller_nodes_equal_the_in_process_run_bit_for_bit() {
    // The controller nodes load the shipped checkpoint and run recovery, the fuzzy phase rule
    // and the actor on board; the in-process run lends the same checkpoint to every
    // intersection. Event-driven decisions make the lockstep schedule depend on the greens.
    let steps = 900;
    let mut o = options(steps, "fuzzylight");
    o.noise = "gaussian:1.0".parse().unwrap();
    let result = run_deployment(o).expect("deployment");
    let d = &result.distributed;
    let r = &result.in_process[0];
    assert_eq!(r.controller, "fuzzylight");
    assert!(
        r.mean_green.is_finite() && r.mean_green != 15.0,
        "greens must come from the actor: {r:?}"
    );
    assert_completed_safely(d);
    assert_same_metrics(&d.world.metrics, &r.metrics);
    assert_eq!(d.world.signals.decisions, r.decisions);
    assert_eq!(d.world.signals.missed_deadlines, 0);
    assert_eq!(d.world.signals.controller_rejected, 0);
    assert_eq!(result.equal_to_in_process, Some(true));
    // FuzzyLight does not decide on the 15 s grid: fewer or more decisions than the grid's.
    let grid_decisions = 4 * steps.div_ceil(15);
    assert_ne!(d.world.signals.decisions, grid_decisions);
}

#[test]
fn controller_nodes_on_the_plain_actor_equal_the_in_process_run_bit_for_bit() {
    // `run --inference plain`: the controller nodes (their config's `inference`) and the
    // in-process run infer through the plain-Rust actor; the lockstep run stays bit-identical.
    let mut o = options(600, "fuzzylight");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.inference = fuzzylight_controller_node::duration::Inference::Plain;
    let result = run_deployment(o).expect("deployment");
    let (d, r) = (&result.distributed, &result.in_process[0]);
    assert!(r.mean_green.is_finite() && r.mean_green != 15.0, "{r:?}");
    assert_completed_safely(d);
    assert_same_metrics(&d.world.metrics, &r.metrics);
    assert_eq!(d.world.signals.decisions, r.decisions);
    assert_eq!(result.equal_to_in_process, Some(true));
}

#[test]
fn an_outage_on_the_link_makes_controllers_fall_back_and_recover() {
    // Loss, duplication and an outage of every link from 300 s to 450 s, in lockstep: the
    // channel announces each undelivered step, so the controllers neither wait nor miss a
    // deadline; three gaps in a row put them on the fixed plan, and the first delivered step
    // after the outage brings them back.
    let mut o = options(900, "max-pressure");
    o.link = fuzzylight_channel_sim::LinkConfig {
        loss: 0.05,
        duplicate: 0.1,
        disconnections: vec![fuzzylight_channel_sim::Window {
            start: 300.0,
            end: 450.0,
        }],
        seed: 3,
        ..Default::default()
    };
    let mut d = Deployment::start(o).expect("deployment");
    let deadline = Instant::now() + Duration::from_secs(120);
    let down = d
        .wait_line(deadline, |l| {
            l.event == "controller_mode" && l.bool("fallback") == Some(true)
        })
        .expect("a fallback during the outage");
    let down_at = down.u64("step").unwrap();
    assert!((300..450).contains(&down_at), "fell back at {down_at}");
    let id = u32::try_from(down.u64("intersection").unwrap()).unwrap();
    let up = d
        .wait_line(deadline, controller_mode(id, false))
        .expect("adaptive control after the outage");
    let up_at = up.u64("step").unwrap();
    assert!((450..=480).contains(&up_at), "back at {up_at}");
    let report = d.finish(Duration::from_secs(120)).unwrap();
    assert_completed_safely(&report);
    assert_eq!(report.world.signals.missed_deadlines, 0, "{report:?}");
    assert!(report.world.signals.controller_fallbacks >= 4, "{report:?}");
}

#[test]
fn keyed_deployment_equals_the_keyed_in_process_run() {
    // Sensors, channel and controllers load their keys from files; the handshakes derive A
    // from them; every message is sealed, checked by the channel, renewed, checked again.
    let mut o = options(600, "fuzzylight");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.key_dir = Some(key_dir("equal"));
    let result = run_deployment(o).expect("deployment");
    let d = &result.distributed;
    let r = &result.in_process[0];
    assert!(d.world.completed);
    assert_same_metrics(&d.world.metrics, &r.metrics);
    assert_eq!(d.world.signals.controller_rejected, 0, "{d:?}");
    assert_eq!(r.rejected_messages, 0);
    assert_eq!(result.equal_to_in_process, Some(true));
}

#[test]
fn a_flood_of_invalid_messages_misses_no_deadline_and_changes_nothing() {
    // 10 000 invalid messages per second for 10 s on the controllers' input keys (garbage,
    // forged tags, plain messages to keyed controllers) while they control City1 in lockstep.
    let steps = 3600;
    let mut o = options(steps, "fuzzylight");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.key_dir = Some(key_dir("flood"));
    o.min_step_ms = 3.0; // the episode lasts longer than the flood
    let keys = o.key_dir.clone();
    let d = Deployment::start(o).expect("deployment");
    let topics = fuzzylight_proto::topics::Topics::new(d.scope()).unwrap();
    let client = d.client_config();
    let rt = attacker_runtime();
    let sent = rt.block_on(async move {
        let session = stranger(client.clone()).await;
        let forged = fuzzylight_proto::encode(&fuzzylight_proto::Envelope::Sealed(
            fuzzylight_proto::Sealed {
                intersection: fuzzylight_proto::IntersectionId(0),
                epoch: 1,
                stream: fuzzylight_proto::StreamKind::Measurement,
                seq: 1 << 40,
                body: vec![1; 100],
                tag: [7; 32],
            },
        ));
        let mut publishers = Vec::new();
        for i in 0..4 {
            let key = topics.intersection(
                fuzzylight_proto::IntersectionId(i),
                fuzzylight_proto::topics::Stream::Y,
            );
            publishers.push(session.declare_publisher(key).await.unwrap());
        }
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        let until = Instant::now() + Duration::from_secs(10);
        let mut sent = 0u64;
        while Instant::now() < until {
            tick.tick().await;
            // 10 per millisecond: a tenth garbage, the rest forged seals.
            for k in 0..10u64 {
                let p = &publishers[(sent % 4) as usize];
                let payload = if k == 0 {
                    vec![0xff; 64]
                } else {
                    forged.clone()
                };
                p.put(payload).await.unwrap();
                sent += 1;
            }
        }
        let _ = session.close().await;
        sent
    });
    let report = d.finish(Duration::from_secs(300)).unwrap();
    assert!(sent >= 90_000, "sent {sent}");
    // The same episode without the flood, in one process, with the same keys.
    let mut world = Scenario::CITY1.load(WorldOptions::default()).unwrap();
    let dir = scratch_dir("flood-model");
    fuzzylight_deploy::models::write_default_model(&dir).unwrap();
    let mut agent = fuzzylight_controller_node::duration::Agent::load(&dir)
        .unwrap()
        .0;
    let config = fuzzylight_harness::experiment::EpisodeConfig {
        keys: fuzzylight_deploy::keys::load(keys.as_deref().unwrap(), 4).unwrap(),
        ..episode(steps, "gaussian:1.0")
    };
    let reference = fuzzylight_harness::experiment::run_episode_with(
        &mut world,
        "city1-default",
        0,
        &NamedStrategy::from_name("fuzzylight").unwrap(),
        &config,
        Some(fuzzylight_harness::experiment::Learning {
            agent: &mut agent,
            explore_seed: None,
            learn: false,
        }),
    )
    .unwrap();
    eprintln!(
        "flood: sent {sent} invalid messages, controllers rejected {}, missed deadlines {}, \
         log ATT {} (in one process, no flood: {})",
        report.world.signals.controller_rejected,
        report.world.signals.missed_deadlines,
        report.world.metrics.log_att,
        reference.metrics.log_att
    );
    assert_completed_safely(&report);
    assert_eq!(report.world.signals.missed_deadlines, 0, "{report:?}");
    assert!(
        report.world.signals.controller_rejected >= sent / 2,
        "the flood must reach the controllers: {} of {sent} rejected",
        report.world.signals.controller_rejected
    );
    assert_same_metrics(&report.world.metrics, &reference.metrics);
}

#[test]
fn realtime_killed_sensor_falls_back_within_two_seconds_of_wall_time_and_recovers() {
    // Real time at 1×: the controller checks its data every 200 ms and calls data older than
    // 1.5 s stopped, so a killed sensor puts it on the fixed plan within 2 s of wall time.
    let mut o = options(24, "max-pressure");
    o.mode = fuzzylight_proto::TimeMode::Realtime;
    o.speed = 1.0;
    let deadline = Instant::now() + Duration::from_secs(30);
    let victim = 0u32;
    let (mut d, sensor) = start_and_kill(o, deadline, 4, victim, ChildRole::Sensor);
    let killed_at = Instant::now();
    d.wait_line(deadline, controller_mode(victim, true))
        .expect("fallback after the kill");
    let took = killed_at.elapsed();
    assert!(took <= Duration::from_secs(2), "fell back after {took:?}");
    d.restart(sensor).unwrap();
    d.wait_line(deadline, controller_mode(victim, false))
        .expect("adaptive control after the sensor's restart");
    let report = d.finish(Duration::from_secs(60)).unwrap();
    assert_completed_safely(&report);
    assert!(report.world.signals.controller_fallbacks >= 1, "{report:?}");
}

#[test]
fn controller_nodes_train_on_board_and_write_their_checkpoints() {
    // Online learning: each controller explores, stores its own transitions, runs a training
    // pass every 10 of them and writes its checkpoint after each pass.
    let save = scratch_dir("online-save");
    let mut o = options(900, "fuzzylight");
    o.in_process = Vec::new();
    o.extra.insert(
        "controller".into(),
        vec![
            "learning.enabled=true".into(),
            "learning.train_every=10".into(),
            format!("learning.save_dir=\"{}\"", save.display()),
        ],
    );
    let d = Deployment::start(o).expect("deployment");
    let report = d.finish(Duration::from_secs(300)).unwrap();
    assert_completed_safely(&report);
    let shipped = scratch_dir("online-shipped");
    fuzzylight_deploy::models::write_default_model(&shipped).unwrap();
    let (_, before) = fuzzylight_controller_node::duration::Agent::load(&shipped).unwrap();
    for i in 0..4 {
        let dir = save.join(format!("i{i}"));
        let (_, meta) = fuzzylight_controller_node::duration::Agent::load(&dir)
            .unwrap_or_else(|e| panic!("checkpoint of intersection {i}: {e}"));
        assert!(
            meta.rounds_trained > before.rounds_trained,
            "intersection {i}: {} passes after {}",
            meta.rounds_trained,
            before.rounds_trained
        );
    }
    let _ = std::fs::remove_dir_all(&save);
    let _ = std::fs::remove_dir_all(&shipped);
}

#[test]
fn tls_deployment_with_access_control_equals_the_in_process_run() {
    // Every node talks to the world's router over TLS with its own certificate, and the
    // router's access control lets each publish only its own keys: the run is unchanged.
    // The sensors take their detections over zenoh, as on another host: sealed by the world.
    let mut o = options(600, "fuzzylight");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.tls = true;
    o.key_dir = Some(key_dir("tls"));
    o.extra
        .insert("world".into(), vec!["feed.zenoh=true".into()]);
    o.extra.insert("sensor".into(), vec!["source=zenoh".into()]);
    let result = run_deployment(o).expect("deployment");
    let d = &result.distributed;
    assert!(d.world.completed);
    assert_eq!(d.world.signals.missed_deadlines, 0, "{d:?}");
    assert_eq!(d.world.signals.controller_rejected, 0, "{d:?}");
    assert_eq!(result.equal_to_in_process, Some(true), "{d:?}");
    assert!(
        std::fs::read_dir(result.log_dir.join("tls"))
            .unwrap()
            .count()
            > 2 * 10,
        "the CA's certificate and a certificate and key per node"
    );
}

#[test]
fn the_main_job_reproduces_its_golden_values() {
    // `fuzzylight run` with no arguments: City1, FuzzyLight with the shipped checkpoint in
    // every controller node, lockstep, Gaussian s = 1 (deploy/tests/integration/golden.rs has
    // the rest).
    let golden: serde_json::Value =
        serde_json::from_str(include_str!("../../../deploy/tests/golden/golden.json")).unwrap();
    let cell = golden
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "main-job/distributed")
        .expect("the main job's golden cell");
    let mut o = LaunchOptions::new(programs());
    o.progress = false;
    o.in_process = Vec::new();
    let d = run_deployment(o).expect("deployment").distributed;
    assert!(d.world.completed, "{d:?}");
    let m = &d.world.metrics;
    assert_eq!(serde_json::json!(m.log_att), cell["log_att"], "{d:?}");
    assert_eq!(serde_json::json!(m.engine_att), cell["engine_att"], "{d:?}");
    assert_eq!(
        serde_json::json!(d.world.signals.decisions),
        cell["decisions"],
        "{d:?}"
    );
    assert_eq!(serde_json::json!(m.state_hash), cell["state_hash"], "{d:?}");
}

#[test]
fn link_faults_have_the_same_effect_in_one_process_and_across_processes() {
    // Issue 13: the controller's link-gap fallback is one state machine, driven by the node and
    // by the in-process episode alike, so a lossy, duplicating link with an outage gives the
    // same run through `bench` and through `run`.
    let mut o = options(3600, "fuzzylight");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.link = fuzzylight_channel_sim::LinkConfig {
        loss: 0.1,
        duplicate: 0.05,
        disconnections: vec![fuzzylight_channel_sim::Window {
            start: 300.0,
            end: 450.0,
        }],
        ..fuzzylight_channel_sim::LinkConfig::default()
    };
    let result = run_deployment(o).expect("deployment");
    let d = &result.distributed;
    let bench = &result.in_process[0];
    let w = &d.world;
    assert!(w.completed, "{d:?}");
    assert!(
        w.signals.controller_fallbacks >= 1,
        "the outage makes every controller fall back: {d:?}"
    );
    // run vs bench
    assert_same_metrics(&w.metrics, &bench.metrics);
    assert_eq!(w.signals.decisions, bench.decisions);
    assert_eq!(result.equal_to_in_process, Some(true));
}

#[test]
fn fusing_controllers_in_lockstep_equal_the_in_process_run_bit_for_bit() {
    // Issue 16: a controller fusing 8 measurements gets, with each decision round, the frames
    // the world kept since its last round; each crosses the channel under its own sequence
    // number (its own noise, loss and duplication), and `run` equals `bench` bit for bit.
    let mut o = options(900, "fuzzylight");
    o.noise = "gaussian:3.0".parse().unwrap();
    o.inference = fuzzylight_controller_node::duration::Inference::Plain;
    o.fuse = Some(fuzzylight_controller_node::recovery::Fusion::window(8, 0.8));
    o.link = fuzzylight_channel_sim::LinkConfig {
        loss: 0.1,
        duplicate: 0.05,
        ..fuzzylight_channel_sim::LinkConfig::default()
    };
    let result = run_deployment(o).expect("deployment");
    let (d, r) = (&result.distributed, &result.in_process[0]);
    assert!(d.world.completed, "{d:?}");
    assert_eq!(d.world.signals.missed_deadlines, 0, "{d:?}");
    assert!(
        d.world.frames_between_rounds > d.world.signals.decisions,
        "rounds must carry the frames between them: {d:?}"
    );
    assert_same_metrics(&d.world.metrics, &r.metrics);
    assert_eq!(d.world.signals.decisions, r.decisions);
    assert_eq!(result.equal_to_in_process, Some(true));
}

#[test]
fn a_cityflow_config_under_its_own_plan_runs_the_world_alone_and_equals_bench() {
    use fuzzylight_harness::experiment::SignalControl;
    let Some(path) = cityflow_config(fuzzylight_sim_world::data::Foreign::Cologne3, false) else {
        return;
    };
    let mut o = options(3600, "max-pressure");
    o.scenario = Scenario::from_cityflow_config(&path).unwrap();
    o.controller = SignalControl::RoadnetPlan;
    o.in_process = vec![SignalControl::RoadnetPlan];
    let result = run_deployment(o).expect("deployment");
    let w = &result.distributed.world;
    assert!(w.completed, "{w:?}");
    assert_eq!(result.distributed.controller, "roadnet-plan");
    assert_eq!(w.metrics.vehicles_left, 42, "{w:?}");
    assert!((w.metrics.engine_att - 75.84321428571428).abs() / 75.84321428571428 <= 1e-4);
    assert_eq!(w.signals.decisions, 0);
    assert_eq!(result.in_process[0].metrics, w.metrics);
    assert_eq!(result.equal_to_in_process, Some(true));
}

/// Security issue (#20), item 3: the lockstep world declares no subscriber it does not drain.
/// A controller's lockstep command travels inside its answer on `i/<id>/ack`, so the world
/// subscribes to `i/<id>/command` only in real time; before, what a stranger put there piled
/// up in the world for the whole run (ten 64 MiB puts: 17 MB → 675 MB). A publisher on
/// `i/0/ack` (the control: the world drains it) matches a subscriber; one on `i/0/command`
/// matches none in lockstep and one in real time.
#[test]
fn the_lockstep_world_subscribes_to_no_command_it_would_not_read() {
    let rt = attacker_runtime();
    for mode in [
        fuzzylight_proto::TimeMode::Lockstep,
        fuzzylight_proto::TimeMode::Realtime,
    ] {
        let mut o = options(3600, "max-pressure");
        o.mode = mode;
        o.in_process = Vec::new();
        if mode == fuzzylight_proto::TimeMode::Lockstep {
            o.min_step_ms = 5.0;
        }
        let d = Deployment::start(o).expect("deployment");
        let topics = fuzzylight_proto::topics::Topics::new(d.scope()).unwrap();
        let client = d.client_config();
        let (ack, command) = rt.block_on(async {
            let session = stranger(client.clone()).await;
            let key = |s| topics.intersection(fuzzylight_proto::IntersectionId(0), s);
            let ack = session
                .declare_publisher(key(fuzzylight_proto::topics::Stream::Ack))
                .await
                .unwrap();
            let command = session
                .declare_publisher(key(fuzzylight_proto::topics::Stream::Command))
                .await
                .unwrap();
            // Wait (with a deadline) until the world's declarations reached this session:
            // the answers' subscriber is there in both modes, and the world declares the
            // commands' (real time) before it; in real time wait for that one too.
            let deadline = Instant::now() + Duration::from_secs(20);
            let realtime = mode == fuzzylight_proto::TimeMode::Realtime;
            while Instant::now() < deadline
                && !(ack.matching_status().await.unwrap().matching()
                    && (!realtime || command.matching_status().await.unwrap().matching()))
            {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            let matched = (
                ack.matching_status().await.unwrap().matching(),
                command.matching_status().await.unwrap().matching(),
            );
            let _ = session.close().await;
            matched
        });
        drop(d);
        assert!(ack, "{mode:?}: the world's answer subscriber is visible");
        assert_eq!(
            command,
            mode == fuzzylight_proto::TimeMode::Realtime,
            "{mode:?}: a subscriber on i/0/command"
        );
    }
}

/// Security issue (#20), item 3: the channel relays the world's intersections only. Plain,
/// well-formed measurements for 10 000 intersection ids the world does not have, put on the
/// channel's input keys while it relays City1 under noise, are dropped before they make any
/// state (no publisher, key lookup or warning each: before, 50 000 such ids stalled the
/// channel and the controllers ran their fixed plans): the run equals the in-process one, and
/// the channel counts them.
#[test]
fn messages_for_intersections_the_world_does_not_have_change_nothing() {
    let steps = 1200;
    let mut o = options(steps, "max-pressure");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.min_step_ms = 2.0; // the episode outlasts the attack
    let d = Deployment::start(o).expect("deployment");
    let topics = fuzzylight_proto::topics::Topics::new(d.scope()).unwrap();
    let client = d.client_config();
    let log_dir = d.log_dir().to_owned();
    let rt = attacker_runtime();
    let unknown = 10_000u32;
    rt.block_on(async move {
        let session = stranger(client.clone()).await;
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        for k in 0..unknown {
            if k % 10 == 0 {
                tick.tick().await; // 10 per millisecond
            }
            let id = fuzzylight_proto::IntersectionId(4 + k);
            let bytes = plain_measurement(id);
            session
                .put(
                    topics.intersection(id, fuzzylight_proto::topics::Stream::YRaw),
                    bytes,
                )
                .await
                .unwrap();
        }
        let _ = session.close().await;
    });
    let report = d.finish(Duration::from_secs(300)).unwrap();
    let (reference, hash) = in_process("max-pressure", &episode(steps, "gaussian:1.0"));
    assert_completed_safely(&report);
    assert_eq!(report.world.signals.missed_deadlines, 0, "{report:?}");
    assert_eq!(report.world.signals.controller_fallbacks, 0, "{report:?}");
    assert_same_metrics(&report.world.metrics, &reference.metrics);
    assert_eq!(report.world.metrics.state_hash, hash);
    // The channel's log: its final counts and few warnings.
    let log = std::fs::read_to_string(log_dir.join("channel-sim.log")).unwrap_or_else(|e| {
        panic!("{}: {e}", log_dir.join("channel-sim.log").display());
    });
    // Without the terminal's colour codes, if the log has them.
    let mut plain = String::with_capacity(log.len());
    let mut chars = log.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            plain.push(c);
        }
    }
    let stopped = plain
        .lines()
        .find(|l| l.contains("channel stopped"))
        .unwrap_or_else(|| panic!("no 'channel stopped' in the channel's log:\n{log}"));
    let dropped: u64 = stopped
        .split("dropped=")
        .nth(1)
        .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no dropped count in {stopped}"));
    let warnings = plain.matches("not relayed here").count();
    eprintln!("unknown ids: channel dropped {dropped}, {warnings} warning lines");
    assert!(dropped >= u64::from(unknown), "{stopped}");
    assert!(warnings <= 20, "{warnings} warning lines: not rate-limited");
}

/// Security issue (#20), item 1: in a keyed lockstep run the answer is sealed whole. An
/// attacker on the port follows the world's ticks and answers every due intersection before
/// its controller can — plain answers with `next_due = 2^63` and a plain request (before: every
/// signal frozen for the episode, log ATT 172.76 → 1515.25, 0 rejected), sealed answers with
/// forged tags, answers for later steps — and publishes forged ticks. Every forged answer is
/// refused and counted by reason, none displaces the genuine one (the world waits for a valid
/// answer), and the run equals the keyed in-process run: log ATT, decisions and state hash.
#[test]
fn forged_lockstep_answers_and_ticks_change_nothing_in_a_keyed_run() {
    use fuzzylight_proto::lockstep::{self, ControllerAck, Coordination, SealedAck, WorldTick};
    use fuzzylight_proto::{Header, IntersectionId, PhaseIndex, PhaseRequest, Seconds};
    let steps = 1200;
    let mut o = options(steps, "max-pressure");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.key_dir = Some(key_dir("forged-answers"));
    let keys = o.key_dir.clone();
    let d = Deployment::start(o).expect("deployment");
    let topics = fuzzylight_proto::topics::Topics::new(d.scope()).unwrap();
    let client = d.client_config();
    let rt = attacker_runtime();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop2 = stop.clone();
    let attack = rt.spawn(async move {
        let session = stranger(client.clone()).await;
        let ticks = session
            .declare_subscriber(topics.world_tick())
            .await
            .unwrap();
        let acks: Vec<_> = answer_publishers(&session, &topics).await;
        let tick_pub = session
            .declare_publisher(topics.world_tick())
            .await
            .unwrap();
        let mut sent = 0u64;
        let forged = |id: IntersectionId, step: u64| {
            let header = Header {
                intersection: id,
                seq: step,
                sim_time: Seconds(step as f64),
                epoch: 1,
            };
            ControllerAck {
                intersection: id,
                step,
                request: Some(PhaseRequest {
                    header,
                    phase: PhaseIndex(0),
                    green: None,
                }),
                command: None,
                next_due: 1 << 63,
                fallback: false,
                fallbacks: 0,
                fallback_decisions: 0,
                rejected: 0,
            }
        };
        while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
            let Ok(Ok(sample)) =
                tokio::time::timeout(Duration::from_millis(50), ticks.recv_async()).await
            else {
                continue;
            };
            let Ok(Coordination::Tick(tick)) = lockstep::decode(&sample.payload().to_bytes())
            else {
                continue; // our own forged ticks come back too
            };
            if tick.tags.is_empty() || tick.step >= 1 << 40 {
                continue;
            }
            for &id in &tick.due {
                let ack = forged(id, tick.step);
                let sealed = SealedAck {
                    intersection: id,
                    step: tick.step,
                    body: lockstep::encode(&Coordination::Ack(ack.clone())),
                    tag: [7; 32],
                };
                for m in [
                    Coordination::Ack(ack.clone()),
                    Coordination::SealedAck(sealed),
                    Coordination::Ack(forged(id, tick.step + 1)),
                ] {
                    acks[id.index()].put(lockstep::encode(&m)).await.unwrap();
                    sent += 1;
                }
            }
            let fake = WorldTick {
                step: 1 << 40,
                tags: tick.tags.iter().map(|&(i, _)| (i, [9; 32])).collect(),
                ..tick
            };
            tick_pub
                .put(lockstep::encode(&Coordination::Tick(fake)))
                .await
                .unwrap();
        }
        let _ = session.close().await;
        sent
    });
    let report = d.finish(Duration::from_secs(300)).unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sent = rt.block_on(attack).unwrap();
    let config = fuzzylight_harness::experiment::EpisodeConfig {
        keys: fuzzylight_deploy::keys::load(keys.as_deref().unwrap(), 4).unwrap(),
        ..episode(steps, "gaussian:1.0")
    };
    let (reference, hash) = in_process("max-pressure", &config);
    let w = &report.world;
    let r = w.signals.rejected_answers;
    eprintln!(
        "forged answers: sent {sent}; refused {r:?}; decisions {} (in one process {}); log ATT \
         {} ({}); missed deadlines {}",
        w.signals.decisions,
        reference.decisions,
        w.metrics.log_att,
        reference.metrics.log_att,
        w.signals.missed_deadlines
    );
    assert_completed_safely(&report);
    assert_eq!(
        w.signals.missed_deadlines, 0,
        "a missed deadline: {report:?}"
    );
    // Three forged answers for every due intersection at (nearly) every tick.
    assert!(
        sent >= 2 * w.signals.decisions,
        "the attack sent only {sent} for {} decisions",
        w.signals.decisions
    );
    assert!(r.unauthenticated > 0 && r.bad_seal > 0, "{r:?}");
    assert!(r.total() * 2 >= sent, "{r:?} of {sent} refused");
    assert_same_metrics(&w.metrics, &reference.metrics);
    assert_eq!(w.signals.decisions, reference.decisions);
    assert_eq!(w.metrics.state_hash, hash, "final world state differs");
}

/// The attacker's publishers on every intersection's answer key.
async fn answer_publishers(
    session: &zenoh::Session,
    topics: &fuzzylight_proto::topics::Topics,
) -> Vec<zenoh::pubsub::Publisher<'static>> {
    let mut out = Vec::new();
    for i in 0..4 {
        let key = topics.intersection(
            fuzzylight_proto::IntersectionId(i),
            fuzzylight_proto::topics::Stream::Ack,
        );
        out.push(session.declare_publisher(key).await.unwrap());
    }
    out
}

/// Peak resident memory (VmHWM, bytes) of each process this test started, by name.
fn children_peak_memory() -> Vec<(String, u64)> {
    let me = std::process::id().to_string();
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(status) = std::fs::read_to_string(entry.path().join("status")) else {
            continue;
        };
        let field = |name: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .map(|v| v.trim().to_owned())
        };
        if field("PPid:").as_deref() != Some(me.as_str()) {
            continue;
        }
        let name = field("Name:").unwrap_or_default();
        let kb: u64 = field("VmHWM:")
            .and_then(|v| v.trim_end_matches("kB").trim().parse().ok())
            .unwrap_or(0);
        out.push((name, kb * 1024));
    }
    out.sort();
    out
}

/// Security issue (#20), items 2–3 of "Done when": a stranger on the port puts a 64 MiB payload
/// on every key a node subscribes to (each intersection's raw and relayed y and features,
/// status, detections, answers and commands, and the world's tick) and plain messages for
/// 10 000 intersection ids the world does not have. zenoh drops every message larger than
/// `zenoh.max_message_size` (2 MiB) as it arrives, so no process buffers the payloads: every
/// node's peak resident memory stays under the bound documented in SECURITY.md (256 MiB), and
/// the run equals the in-process one.
#[test]
fn huge_payloads_on_every_subscribed_key_leave_every_process_bounded_and_change_nothing() {
    use fuzzylight_proto::topics::Stream;
    const BOUND: u64 = 256 << 20;
    let steps = 1200;
    let mut o = options(steps, "max-pressure");
    o.noise = "gaussian:1.0".parse().unwrap();
    o.min_step_ms = 5.0; // the episode outlasts the attack
    let d = Deployment::start(o).expect("deployment");
    let topics = fuzzylight_proto::topics::Topics::new(d.scope()).unwrap();
    let client = d.client_config();
    let rt = attacker_runtime();
    let (huge, small) = rt.block_on(async move {
        let session = stranger(client.clone()).await;
        let payload = zenoh::bytes::ZBytes::from(vec![0x5a_u8; 64 << 20]);
        let mut keys = vec![topics.world_tick()];
        for i in 0..4 {
            for s in [
                Stream::YRaw,
                Stream::FeaturesRaw,
                Stream::Y,
                Stream::Features,
                Stream::Status,
                Stream::Detections,
                Stream::Ack,
                Stream::Command,
            ] {
                keys.push(topics.intersection(fuzzylight_proto::IntersectionId(i), s));
            }
        }
        let mut huge = 0u64;
        for key in &keys {
            session.put(key, payload.clone()).await.unwrap();
            huge += 1;
        }
        let mut small = 0u64;
        for k in 0..10_000u32 {
            let id = fuzzylight_proto::IntersectionId(4 + k);
            let bytes = plain_measurement(id);
            session
                .put(topics.intersection(id, Stream::YRaw), bytes)
                .await
                .unwrap();
            small += 1;
        }
        let _ = session.close().await;
        (huge, small)
    });
    // The high-water marks, read while every node still runs.
    let peaks = children_peak_memory();
    let report = d.finish(Duration::from_secs(600)).unwrap();
    let (reference, hash) = in_process("max-pressure", &episode(steps, "gaussian:1.0"));
    eprintln!(
        "huge payloads: {huge} × 64 MiB and {small} unknown ids sent; peak resident memory: {}",
        peaks
            .iter()
            .map(|(n, b)| format!("{n} {} MiB", b >> 20))
            .collect::<Vec<_>>()
            .join(", ")
    );
    assert!(peaks.len() >= 4, "the nodes' processes: {peaks:?}");
    for (name, peak) in &peaks {
        assert!(
            *peak < BOUND,
            "{name}: peak resident memory {} MiB",
            peak >> 20
        );
    }
    assert_completed_safely(&report);
    assert_eq!(report.world.signals.missed_deadlines, 0, "{report:?}");
    assert_same_metrics(&report.world.metrics, &reference.metrics);
    assert_eq!(report.world.metrics.state_hash, hash);
}

/// A plain, well-formed measurement of intersection `id`, encoded (what a stranger can put on
/// the channel's input keys of an unkeyed run).
fn plain_measurement(id: fuzzylight_proto::IntersectionId) -> Vec<u8> {
    let m = fuzzylight_proto::Message::Measurement(fuzzylight_proto::Measurement {
        header: fuzzylight_proto::Header {
            intersection: id,
            seq: 1,
            sim_time: fuzzylight_proto::Seconds(1.0),
            epoch: 1,
        },
        fingerprint: [0; 32],
        z: 1,
        m: 1,
        values: vec![0.0],
    });
    fuzzylight_proto::encode(&fuzzylight_proto::Envelope::Plain(m))
}

/// The multi-threaded runtime an attacker's zenoh session runs on (zenoh needs one).
fn attacker_runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// A stranger's zenoh session: a client of the deployment's router (`client`: its
/// [`Deployment::client_config`]), with no key and no certificate — a process of the run's own
/// user, who alone can reach the default run's socket.
async fn stranger(client: fuzzylight_runtime::ZenohConfig) -> zenoh::Session {
    fuzzylight_runtime::open_session(&client).await.unwrap()
}
