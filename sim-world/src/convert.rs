//! Conversions from the world's types to the protocol's: intersection layouts, detections and
//! signal status. The world node and the in-process episodes (`fuzzylight_harness::experiment`)
//! both use these, so both hand the pipelines the same inputs.

use anyhow::{Context, Result, bail};
use fuzzylight_proto::{
    Detection, Header, LaneGeometry, LaneIndex, PhaseIndex, SensorLayout, SignalStatus,
};

use crate::{IntersectionLayout, IntersectionObservation, LaneInfo, World};

/// The layouts sensors and controllers share, one per signal of `world`; an intersection the
/// controllers cannot take yet is named with the reason (its shape, not a derived symptom).
pub fn sensor_layouts(world: &World) -> Result<Vec<SensorLayout>> {
    (0..world.signals().len())
        .map(|i| {
            let layout = world.layout(i).map_err(|e| {
                anyhow::anyhow!(
                    "{e}; the controllers take only the benchmark's 4-approach × 3-lane \
                     intersections yet (`fuzzylight layout ROADNET` shows every intersection's \
                     lanes, movements and phases; `--controller roadnet-plan` runs the roadnet's \
                     own plan)"
                )
            })?;
            sensor_layout(layout)
        })
        .collect::<Result<Vec<_>>>()
        .context("building the intersection layouts")
}

/// The layout sensors and controllers share, from the world's layout of one intersection.
pub fn sensor_layout(layout: &IntersectionLayout) -> Result<SensorLayout> {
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
    let to_u8 = |v: usize| u8::try_from(v).context("lane index out of range");
    let downstream = layout
        .downstream
        .iter()
        .map(|d| Ok([to_u8(d[0])?, to_u8(d[1])?, to_u8(d[2])?]))
        .collect::<Result<Vec<_>>>()?;
    let mut phase_lanes = Vec::new();
    for phase in 1..=SensorLayout::PHASES {
        let lanes = layout
            .phase_lanes
            .get(phase)
            .with_context(|| format!("intersection {} has no phase {phase}", layout.id))?;
        match lanes.as_slice() {
            &[a, b] => phase_lanes.push([to_u8(a)?, to_u8(b)?]),
            other => bail!(
                "intersection {}: phase {phase} serves {} controlled lanes, expected 2",
                layout.id,
                other.len()
            ),
        }
    }
    let out = SensorLayout {
        name: layout.id.clone(),
        entering: lanes(&layout.entering),
        exiting: lanes(&layout.exiting),
        downstream,
        phase_lanes,
    };
    out.validate()?;
    Ok(out)
}

/// Every vehicle on the entering lanes (0..12) and exiting lanes (12..24), front first.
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
