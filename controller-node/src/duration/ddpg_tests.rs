//! Behavioural tests of the whole agent: seeding, acting, learning on toy problems, determinism.

use std::path::PathBuf;

use super::{Agent, DdpgConfig, SegmentState, Transition};

// The agent's inputs are shared with the benchmarks (`benches/ddpg.rs`).
pub(crate) use crate::testing::{random_state, toy_transitions};

/// An empty directory of its own under the system's temp dir.
pub(crate) fn scratch_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("fuzzylight-duration-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn same_seed_same_weights_other_seed_other_weights() {
    let a = Agent::new(DdpgConfig::default(), 1).unwrap();
    let b = Agent::new(DdpgConfig::default(), 1).unwrap();
    let c = Agent::new(DdpgConfig::default(), 2).unwrap();
    let (wa, wc) = (a.all_weights(), c.all_weights());
    assert_eq!(wa, b.all_weights());
    for ((name, x), (_, y)) in wa.iter().zip(&wc) {
        if !name.ends_with(".bias") {
            assert_ne!(x, y, "{name} equal across seeds");
        }
    }
    // Targets start as exact copies; actor and critic bodies are initialised independently.
    for (online, target) in online_and_target(&a) {
        assert_eq!(online, target);
    }
    let actor_embed = &a.actor.params.flat_values()[0];
    let critic_embed = &a.critic.params.flat_values()[0];
    assert_eq!(actor_embed.0, "nnfm.embed.weight");
    assert_ne!(actor_embed.1, critic_embed.1);
}

#[test]
fn agent_can_move_between_threads() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Agent>();
    send_sync::<super::OuNoise>();
    let agent = Agent::new(DdpgConfig::default(), 1).unwrap();
    let dbg = format!("{agent:?}");
    assert!(dbg.contains("rounds_trained: 0"), "{dbg}");
}

#[test]
fn act_gives_bounded_seconds_and_batch_agrees() {
    let agent = Agent::new(DdpgConfig::default(), 5).unwrap();
    let states: Vec<_> = (0..8).map(random_state).collect();
    let phases: Vec<usize> = (0..8).map(|i| i % 4).collect();
    let batch = agent.act_batch_at(&states, &phases, None);
    assert_eq!(batch.len(), 8);
    for ((s, &p), &(h_b, t_b)) in states.iter().zip(&phases).zip(&batch) {
        let (h, t) = agent.act_at(s, p, None);
        assert!(h > 0.0 && h < 1.0, "{h}");
        assert_eq!(t, (h * 40.0).clamp(5.0, 40.0));
        assert!(
            (h - h_b).abs() < 1e-6 && (t - t_b).abs() < 1e-4,
            "{h} {h_b} {t} {t_b}"
        );
    }
    assert!(agent.act_batch_at(&[], &[], None).is_empty());
}

#[test]
fn exploration_noise_moves_action_and_seconds_together() {
    let agent = Agent::new(DdpgConfig::default(), 5).unwrap();
    let s = random_state(1);
    let (h, _) = agent.act_at(&s, 2, None);
    let mut noise = agent.noise(9);
    let mut reference = agent.noise(9);
    let mut moved = false;
    for _ in 0..50 {
        let (a, t) = agent.act_at(&s, 2, Some(&mut noise));
        let eps = reference.sample();
        assert!((a - (h + eps / 40.0).clamp(0.0, 1.0)).abs() < 1e-6);
        assert!((t - (h * 40.0 + eps).clamp(5.0, 40.0)).abs() < 1e-4);
        moved |= (a - h).abs() > 1e-3;
    }
    assert!(moved);
    // One process per state in the batched path.
    let mut noises = vec![agent.noise(1), agent.noise(2)];
    let out = agent.act_batch_at(&[s, s], &[2, 2], Some(&mut noises));
    assert_ne!(out[0], out[1]);
}

#[test]
fn a_state_without_lanes_gets_the_minimum_green_and_is_not_stored() {
    let mut agent = Agent::new(DdpgConfig::default(), 5).unwrap();
    assert_eq!(agent.act(&Vec::new(), None), (0.0, 5.0));
    agent.store(Transition {
        s: Vec::new(),
        a: 0.5,
        r: -1.0,
        s_next: vec![[1.0; 4]],
    });
    assert_eq!(agent.replay_len(), 0);
}

#[test]
fn phases_of_any_number_of_lanes_share_one_network() {
    // One, two (the fast path), three and five lanes, in one batch and one by one.
    let agent = Agent::new(DdpgConfig::default(), 5).unwrap();
    let rows = |n: usize, seed: u64| -> Vec<[f32; 4]> { random_state(seed)[..n].to_vec() };
    let states = vec![rows(1, 1), rows(2, 2), rows(3, 3), rows(5, 4)];
    let batch = agent.act_batch(&states, None);
    for (s, &(h_b, _)) in states.iter().zip(&batch) {
        let (h, _) = agent.act(s, None);
        assert!(h > 0.0 && h < 1.0, "{h}");
        assert!(
            (h - h_b).abs() < 1e-5,
            "{} lanes: {h} alone, {h_b} batched",
            s.len()
        );
    }
    // The masked general path equals the two-lane fast path on two lanes.
    let two = vec![rows(2, 2), rows(2, 2)];
    let mixed = vec![rows(2, 2), rows(3, 3)];
    let fast = agent.actor_h(&two)[0];
    let general = agent.actor_h(&mixed)[0];
    assert!((fast - general).abs() < 1e-5, "{fast} vs {general}");
    // The order of a phase's lanes does not matter (attention and mean are symmetric).
    let mut reversed = rows(3, 3);
    reversed.reverse();
    let h3 = agent.actor_h(&[rows(3, 3)])[0];
    assert!((agent.actor_h(&[reversed])[0] - h3).abs() < 1e-5);
}

#[test]
fn train_pass_waits_for_a_full_batch() {
    let mut agent = Agent::new(DdpgConfig::default(), 5).unwrap();
    let before = agent.all_weights();
    for t in toy_transitions(19, 1, |_, _| -1.0) {
        agent.store(t);
    }
    let stats = agent.train_pass();
    assert_eq!(stats.steps, 0);
    assert_eq!(agent.rounds_trained(), 0);
    assert_eq!(agent.all_weights(), before);
    agent.store(toy_transitions(1, 2, |_, _| -1.0).remove(0));
    let stats = agent.train_pass();
    assert_eq!((stats.steps, agent.rounds_trained()), (200, 1));
    assert!(stats.critic_loss.is_finite() && stats.actor_loss.is_finite());
    assert_ne!(agent.all_weights(), before);
}

#[test]
fn replay_keeps_the_newest_transitions() {
    let cfg = DdpgConfig {
        replay_capacity: 25,
        ..DdpgConfig::default()
    };
    let mut agent = Agent::new(cfg, 5).unwrap();
    let ts = toy_transitions(40, 1, |_, a| a);
    for t in &ts {
        agent.store(t.clone());
    }
    assert_eq!(agent.replay_len(), 25);
    assert_eq!(agent.replay_items(), ts[15..]);
}

fn mse(agent: &Agent, ts: &[Transition]) -> f32 {
    let states: Vec<_> = ts.iter().map(|t| t.s.clone()).collect();
    let actions: Vec<_> = ts.iter().map(|t| t.a).collect();
    let q = agent.q_values(&states, &actions);
    q.iter()
        .zip(ts)
        .map(|(q, t)| (q - t.r).powi(2))
        .sum::<f32>()
        / ts.len() as f32
}

#[test]
fn critic_fits_a_state_dependent_reward() {
    // γ = 0: Q(s, a) must become r(s) = −0.1 · (vehicles on the chosen phase's two lanes).
    let cfg = DdpgConfig {
        gamma: 0.0,
        reward_scale: 1.0,
        ..DdpgConfig::default()
    };
    let lanes = cfg.phase_lanes.0;
    let reward = |(s, p): &(SegmentState, usize), _a: f32| -> f32 {
        -0.1 * lanes[*p]
            .iter()
            .map(|&l| s[l].iter().sum::<f32>())
            .sum::<f32>()
    };
    let train = toy_transitions(400, 7, reward);
    let held_out = toy_transitions(200, 8, reward);
    let mut agent = Agent::new(cfg, 3).unwrap();
    for t in &train {
        agent.store(t.clone());
    }
    let (before, before_held) = (mse(&agent, &train), mse(&agent, &held_out));
    let mut passes = Vec::new();
    for _ in 0..4 {
        passes.push(agent.train_pass().critic_loss);
    }
    let (after, after_held) = (mse(&agent, &train), mse(&agent, &held_out));
    // Predicting the mean reward would leave the variance (~0.3 here).
    let mean = held_out.iter().map(|t| t.r).sum::<f32>() / 200.0;
    let var = held_out.iter().map(|t| (t.r - mean).powi(2)).sum::<f32>() / 200.0;
    eprintln!(
        "critic mse {before} -> {after}, held out {before_held} -> {after_held} (var {var}); pass losses {passes:?}"
    );
    assert!(after < before / 10.0, "train mse {before} -> {after}");
    assert!(
        after_held < var / 3.0,
        "held-out mse {after_held}, reward variance {var}"
    );
    assert!(passes[3] < passes[0] / 3.0, "pass losses {passes:?}");
}

fn mean_h(agent: &Agent) -> f32 {
    let states: Vec<_> = (0..64).map(|i| random_state(1000 + i)).collect();
    let phases: Vec<_> = (0..64).map(|i| i as usize % 4).collect();
    agent.actor_h_at(&states, &phases).iter().sum::<f32>() / 64.0
}

#[test]
fn actor_moves_towards_the_better_action() {
    // Q*(s, a) = −(a − 0.8)²; the actor's lr is raised from 1e-5 so a few passes suffice.
    let cfg = DdpgConfig {
        gamma: 0.0,
        reward_scale: 1.0,
        actor_lr: 1e-4,
        ..DdpgConfig::default()
    };
    let mut agent = Agent::new(cfg, 21).unwrap();
    for t in toy_transitions(1000, 9, |_, a| -(a - 0.8).powi(2)) {
        agent.store(t);
    }
    let start = mean_h(&agent);
    let mut trace = vec![start];
    for _ in 0..5 {
        agent.train_pass();
        trace.push(mean_h(&agent));
    }
    let end = *trace.last().unwrap();
    eprintln!("mean h over passes: {trace:?}");
    assert!(
        (end - 0.8).abs() < 0.5 * (start - 0.8).abs(),
        "mean h {trace:?}"
    );
    // The learned critic prefers 0.8 to the starting action.
    let s = [random_state(1)];
    let q = agent.q_values_at(&[s[0], s[0]], &[0, 0], &[0.8, start]);
    assert!(q[0] > q[1], "{q:?}");
}

#[test]
fn short_training_run_is_bit_identical_for_the_same_seed() {
    let cfg = DdpgConfig {
        updates_per_pass: 30,
        ..DdpgConfig::default()
    };
    let ts = toy_transitions(100, 4, |(s, _), a| -s[1].iter().sum::<f32>() * a);
    let run = |seed| {
        let mut agent = Agent::new(cfg.clone(), seed).unwrap();
        let mut stats = Vec::new();
        for chunk in ts.chunks(50) {
            for t in chunk {
                agent.store(t.clone());
            }
            let st = agent.train_pass();
            stats.push((st.critic_loss.to_bits(), st.actor_loss.to_bits()));
        }
        (agent, stats)
    };
    let (a, sa) = run(11);
    let (b, sb) = run(11);
    let (c, _) = run(12);
    assert_eq!(sa, sb);
    assert_eq!(a.all_weights(), b.all_weights());
    let states: Vec<_> = (0..5).map(random_state).collect();
    let phases = [0, 1, 2, 3, 1];
    let ha: Vec<u32> = a
        .actor_h_at(&states, &phases)
        .iter()
        .map(|x| x.to_bits())
        .collect();
    let hb: Vec<u32> = b
        .actor_h_at(&states, &phases)
        .iter()
        .map(|x| x.to_bits())
        .collect();
    assert_eq!(ha, hb);
    assert_ne!(a.all_weights(), c.all_weights());
    // Training changed the targets, but only partly towards the online networks (τ = 0.1).
    let init = Agent::new(cfg, 11).unwrap();
    let [(_, target_actor), (critic, target_critic)] = online_and_target(&a);
    let [(_, initial_target_actor), _] = online_and_target(&init);
    assert_ne!(target_actor, initial_target_actor);
    assert_ne!(critic, target_critic);
}

type Weights = Vec<(String, Vec<f32>)>;

/// The actor's and the critic's weights, each beside its target network's.
fn online_and_target(agent: &Agent) -> [(Weights, Weights); 2] {
    [
        (
            agent.actor.params.flat_values(),
            agent.target_actor.params.flat_values(),
        ),
        (
            agent.critic.params.flat_values(),
            agent.target_critic.params.flat_values(),
        ),
    ]
}

#[test]
fn actor_update_changes_the_actor_and_not_the_critic() {
    let mut agent = Agent::new(
        DdpgConfig {
            actor_lr: 1e-3,
            ..DdpgConfig::default()
        },
        5,
    )
    .unwrap();
    for t in toy_transitions(40, 9, |_, a| -(a - 0.8).powi(2)) {
        agent.store(t);
    }
    let before = agent.all_weights();
    agent.test_actor_step();
    let after = agent.all_weights();
    let changed = |prefix: &str| {
        before
            .iter()
            .zip(&after)
            .filter(|((n, _), _)| n.starts_with(prefix))
            .any(|((_, a), (_, b))| a != b)
    };
    assert!(changed("actor/"), "the actor step must move the actor");
    assert!(
        !changed("critic/"),
        "the actor step must not touch the critic"
    );
    assert!(!changed("target_"), "targets move only in the soft update");
}

#[test]
fn critic_loss_falls_on_a_fixed_batch() {
    let mut agent = Agent::new(DdpgConfig::default(), 6).unwrap();
    for t in toy_transitions(40, 10, |_, a| -(a - 0.3).powi(2) * 4.0) {
        agent.store(t);
    }
    let losses = agent.test_critic_steps_on_fixed_batch(60);
    let (first, last) = (losses[0], *losses.last().unwrap());
    assert!(
        last < 0.2 * first,
        "critic loss {first} -> {last}: {losses:?}"
    );
}

#[test]
fn plain_inference_follows_the_actor_through_training_and_gives_candles_greens() {
    use crate::duration::{Inference, PhaseState, benchmark_phase_state};
    let mut candle = Agent::new(DdpgConfig::default(), 11).unwrap();
    let mut plain = Agent::new(DdpgConfig::default(), 11).unwrap();
    plain.set_inference(Inference::Plain);
    assert_eq!(
        (candle.inference(), plain.inference()),
        (Inference::Candle, Inference::Plain)
    );
    let states: Vec<PhaseState> = (0..40)
        .map(|i| benchmark_phase_state(&random_state(100 + i), i as usize % 4))
        .collect();
    let compare = |a: &Agent, b: &Agent| {
        let (ha, hb) = (a.actor_h(&states), b.actor_h(&states));
        for (x, y) in ha.iter().zip(&hb) {
            assert!((x - y).abs() <= 1e-6, "candle {x} plain {y}");
        }
        ha
    };
    let before = compare(&candle, &plain);
    for t in toy_transitions(200, 3, |_, a| -a) {
        candle.store(t.clone());
        plain.store(t);
    }
    // Training runs on candle in both: the same updates; the plain copy is refreshed.
    candle.train_pass();
    plain.train_pass();
    let after = compare(&candle, &plain);
    assert_ne!(before, after, "the training pass changed the actor");
    for s in &states {
        let (c, p) = (candle.act(s, None).1, plain.act(s, None).1);
        assert!((c - p).abs() <= 40e-6, "green: candle {c} s, plain {p} s");
    }
}
