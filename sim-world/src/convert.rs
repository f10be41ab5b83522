//! Conversions from the world's types to the protocol's: intersection layouts, detections and
//! signal status. The world node and the in-process episodes (`fuzzylight_harness::experiment`)
//! both use these, so both hand the pipelines the same inputs.

use anyhow::{Context, Result, bail};
use fuzzylight_proto::{
    Detection, Header, LaneGeometry, LaneIndex, LayoutPhase, PhaseIndex, SensorLayout, SignalStatus,
};

use crate::{IntersectionLayout, IntersectionObservation, LaneInfo, SignalConfig, World};

/// The layouts sensors and controllers share, one per signal of `world` (the intersections a
/// controller takes; the others run their own plan, [`World::uncontrolled`]). Under the
/// world's signal timing.
pub fn sensor_layouts(world: &World) -> Result<Vec<SensorLayout>> {
    let cfg = world.signal_config();
    if world.signals().is_empty() && !world.uncontrolled().is_empty() {
        let reasons: Vec<String> = world.uncontrolled().iter().map(|e| e.to_string()).collect();
        bail!(
            "no intersection has anything for a controller to decide ({}); \
             `--controller roadnet-plan` runs the roadnet's own plan, and `fuzzylight layout \
             ROADNET` shows every intersection's lanes, movements and phases",
            reasons.join("; ")
        );
    }
    world
        .signals()
        .iter()
        .map(|layout| sensor_layout(layout, cfg))
        .collect::<Result<Vec<_>>>()
        .context("building the intersection layouts")
}

/// The layout sensors and controllers share, from the world's layout of one intersection
/// whose clearances are timed by `cfg` (each green's yellow change and red clearance).
pub fn sensor_layout(layout: &IntersectionLayout, cfg: &SignalConfig) -> Result<SensorLayout> {
    let lanes = |infos: &[LaneInfo]| {
        infos
            .iter()
            .map(|l| LaneGeometry {
                lane_id: l.lane_id.clone(),
                length: l.length,
                road_length: l.road_length,
            })
            .collect::<Vec<_>>()
    };
    let id = &layout.id;
    let to_u8 = |v: usize| {
        u8::try_from(v).with_context(|| format!("intersection {id}: index {v} is over 255"))
    };
    let downstream = layout
        .downstream
        .iter()
        .map(|d| d.iter().map(|&x| to_u8(x)).collect::<Result<Vec<_>>>())
        .collect::<Result<Vec<_>>>()?;
    let phases = layout
        .plan
        .greens()
        .iter()
        .map(|&p| {
            Ok(LayoutPhase {
                index: to_u8(p)?,
                lanes: layout.phase_lanes[p]
                    .iter()
                    .map(|&l| to_u8(l))
                    .collect::<Result<Vec<_>>>()?,
                clearance_steps: layout.plan.clearance_steps_after(p, cfg),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let out = SensorLayout {
        name: layout.id.clone(),
        entering: lanes(&layout.entering),
        exiting: lanes(&layout.exiting),
        downstream,
        phases,
    };
    out.validate()?;
    Ok(out)
}

/// Every vehicle on the entering lanes (0..n) and exiting lanes (n..n + k), front first.
pub fn detections_of(obs: &IntersectionObservation, out: &mut Vec<Detection>) {
    out.clear();
    for (index, lane) in obs.entering.iter().chain(&obs.exiting).enumerate() {
        for v in &lane.vehicles {
            out.push(Detection {
                lane: LaneIndex(index as u8),
                to_stop_line: v.to_stop_line,
                speed: v.speed,
            });
        }
    }
}

/// The signal's status as its controller sees it.
pub fn signal_status(world: &World, i: usize, header: Header) -> SignalStatus {
    let s = world.signal_state(i);
    SignalStatus {
        header,
        current_green: PhaseIndex(s.current_green as u8),
        in_clearance: s.in_clearance,
        requested: PhaseIndex(s.requested as u8),
        elapsed_steps: s.elapsed_steps,
    }
}
