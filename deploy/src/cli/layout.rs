//! `fuzzylight layout`: every signalised intersection of a roadnet as controllers see it — its
//! lanes, movements, green and clearance phases (the rule: `fuzzylight_sim_world::junction`),
//! and why an intersection is left uncontrolled.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use fuzzylight_sim_world::layout::junctions_of;
use fuzzylight_sim_world::roadnet::Movement;
use fuzzylight_sim_world::{JunctionReport, PhaseKind, Scenario};
use serde_json::{Value, json};

/// `fuzzylight layout`.
#[derive(Debug, Args)]
pub struct LayoutArgs {
    /// Roadnet JSON (plain or `.gz`).
    #[arg(
        required_unless_present = "cityflow_config",
        conflicts_with = "cityflow_config"
    )]
    pub roadnet: Option<PathBuf>,
    /// A CityFlow `config.json`: its roadnet.
    #[arg(long, value_name = "CONFIG.json")]
    pub cityflow_config: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fuzzylight layout`.
pub fn execute(args: &LayoutArgs) -> Result<ExitCode> {
    let path = match (&args.roadnet, &args.cityflow_config) {
        (Some(r), _) => r.clone(),
        (None, Some(c)) => match Scenario::from_cityflow_config(c)? {
            Scenario::CityFlow { config, .. } => PathBuf::from(&config.roadnet_path),
            _ => unreachable!("a CityFlow config gives a CityFlow scenario"),
        },
        (None, None) => anyhow::bail!("give a roadnet file or --cityflow-config"),
    };
    let text = fuzzylight_sim_world::read_text(&path)?;
    let reports = junctions_of(&text, &path.display().to_string())
        .with_context(|| format!("reading {}", path.display()))?;
    if args.json {
        let v = json!({
            "roadnet": path.display().to_string(),
            "intersections": reports.iter().map(to_json).collect::<Vec<_>>(),
        });
        write_stdout(&format!("{v}\n"))?;
    } else {
        write_stdout(&print_text(&path, &reports))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Writes `text` to stdout; a closed pipe (`| head`) is not an error.
fn write_stdout(text: &str) -> Result<()> {
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn kind(m: Movement) -> &'static str {
    match m {
        Movement::Left => "turn_left",
        Movement::Straight => "go_straight",
        Movement::Right => "turn_right",
    }
}

fn phase_kind(k: PhaseKind) -> &'static str {
    match k {
        PhaseKind::Green => "green",
        PhaseKind::Clearance => "clearance",
    }
}

fn to_json(r: &JunctionReport) -> Value {
    let j = &r.junction;
    let lanes = |ls: &[fuzzylight_sim_world::LaneInfo]| {
        ls.iter()
            .map(|l| json!({"id": l.lane_id, "length": l.length, "road_length": l.road_length}))
            .collect::<Vec<_>>()
    };
    json!({
        "id": j.id,
        "controlled": j.uncontrolled.is_none(),
        "uncontrolled_because": j.uncontrolled,
        "entering": lanes(&j.entering),
        "exiting": lanes(&j.exiting),
        "movements": j.movements.iter().map(|m| json!({
            "index": m.index, "type": kind(m.kind), "from": m.from_road, "to": m.to_road,
            "lanes": m.lanes, "exits": m.exits, "always_green": m.always_green,
        })).collect::<Vec<_>>(),
        "phases": j.phases.iter().map(|p| json!({
            "index": p.index, "time": p.time, "kind": phase_kind(p.kind),
            "movements": p.movements, "why": (!p.why.is_empty()).then_some(p.why),
        })).collect::<Vec<_>>(),
        "green_phases": j.green_phases(),
        "controller_phases": r.controller_phases.as_ref().ok(),
        "runs_own_plan_because": r.controller_phases.as_ref().err(),
    })
}

fn print_text(path: &std::path::Path, reports: &[JunctionReport]) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    macro_rules! say {
        ($($t:tt)*) => {{
            let _ = writeln!(out, $($t)*);
        }};
    }
    let controlled = reports
        .iter()
        .filter(|r| r.junction.uncontrolled.is_none())
        .count();
    say!(
        "{}: {} signalised intersection{}, {} with something to control",
        path.display(),
        reports.len(),
        if reports.len() == 1 { "" } else { "s" },
        controlled
    );
    for r in reports {
        let j = &r.junction;
        say!();
        match &j.uncontrolled {
            None => say!(
                "intersection {}: controlled, green phases {:?}",
                j.id,
                j.green_phases()
            ),
            Some(why) => say!("intersection {}: uncontrolled: {why}", j.id),
        }
        let names = |ls: &[fuzzylight_sim_world::LaneInfo]| {
            ls.iter()
                .map(|l| format!("{} ({:.1} m)", l.lane_id, l.length))
                .collect::<Vec<_>>()
                .join(", ")
        };
        say!(
            "  entering lanes ({}): {}",
            j.entering.len(),
            names(&j.entering)
        );
        say!(
            "  exiting lanes ({}): {}",
            j.exiting.len(),
            names(&j.exiting)
        );
        say!("  movements:");
        for m in &j.movements {
            say!(
                "    {:>3} {:<11} {} -> {}  lanes {:?}{}",
                m.index,
                kind(m.kind),
                m.from_road,
                m.to_road,
                m.lanes,
                if m.always_green {
                    "  (green in every phase)"
                } else {
                    ""
                }
            );
        }
        say!("  phases:");
        for p in &j.phases {
            say!(
                "    {:>3} {:>6} s  {:<9} movements {:?}{}",
                p.index,
                p.time,
                phase_kind(p.kind),
                p.movements,
                if p.why.is_empty() {
                    String::new()
                } else {
                    format!("  ({})", p.why)
                }
            );
        }
        match &r.controller_phases {
            Ok(phases) => say!("  controllers choose among phases {phases:?}"),
            Err(why) => say!("  no controller: it runs its own plan ({why})"),
        }
    }
    out
}
