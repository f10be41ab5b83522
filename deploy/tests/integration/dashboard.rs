//! The live dashboard in a real browser: `fuzzylight run --ui` on a paced lockstep run, the
//! page opened in headless Chromium (Debian's `chromium`; `.ci/run` installs it where missing),
//! and the phase and queues the page shows for every signal checked against the world's own
//! state at that step, from the in-process run of the same episode (bit-identical to the
//! distributed one). A screenshot is saved.

use std::io::Read;
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fuzzylight_harness::experiment::{
    EpisodeConfig, EpisodeTap, NamedStrategy, run_episode_tapped,
};
use fuzzylight_sim_world::observation::IntersectionObservation;
use fuzzylight_sim_world::{Scenario, SignalEvent, World};

use crate::util::{fuzzylight, temp_dir};

/// Chromium, or `None` outside CI (the test then says SKIPPED); under `CI=true` a missing
/// browser fails the test.
fn chromium() -> Option<PathBuf> {
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        if let Ok(out) = Command::new("which").arg(name).output()
            && out.status.success()
        {
            let path = String::from_utf8_lossy(&out.stdout).trim().to_owned();
            if !path.is_empty() {
                return Some(PathBuf::from(path));
            }
        }
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "headless Chromium is not installed (Debian: apt-get install chromium); under CI=true \
         nothing passes by skipping"
    );
    eprintln!("SKIPPED: no chromium on PATH");
    None
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn http_get(addr: SocketAddr, path: &str) -> Option<String> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(1)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    std::io::Write::write_all(
        &mut s,
        format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes(),
    )
    .ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    Some(out)
}

/// The value of `attr="..."` in `tag`.
fn attr<'a>(tag: &'a str, attr: &str) -> Option<&'a str> {
    let key = format!("{attr}=\"");
    let start = tag.find(&key)? + key.len();
    let end = start + tag[start..].find('"')?;
    Some(&tag[start..end])
}

/// Waiting vehicles per incoming road.
type Queues = Vec<(String, u32)>;

/// What the page shows: per signal row, (step, roadnet phase, [(road, waiting)]).
type Shown = Vec<(u64, usize, Queues)>;

fn parse_rows(dom: &str) -> Shown {
    let mut rows = Vec::new();
    for row in dom.split("<tr ").skip(1) {
        let head = &row[..row.find('>').unwrap_or(row.len())];
        let (Some(_), Some(step), Some(phase)) = (
            attr(head, "data-signal"),
            attr(head, "data-step"),
            attr(head, "data-phase"),
        ) else {
            continue;
        };
        let body = &row[..row.find("</tr>").unwrap_or(row.len())];
        let queues = body
            .split("<span ")
            .filter(|s| s.starts_with("class=\"q queue\""))
            .map(|s| {
                (
                    attr(s, "data-road").unwrap_or_default().to_owned(),
                    attr(s, "data-waiting")
                        .and_then(|w| w.parse().ok())
                        .expect("a queue's waiting count"),
                )
            })
            .collect();
        rows.push((step.parse().unwrap(), phase.parse().unwrap(), queues));
    }
    rows
}

/// The world's own state at one step, read from the in-process episode: per signal, the phase
/// it shows and the waiting vehicles per incoming road (by lane id, `<road>_<k>`).
struct Truth {
    at: u64,
    seen: Option<Vec<(usize, Queues)>>,
}

impl EpisodeTap for Truth {
    fn after_step(&mut self, world: &World, _events: &[SignalEvent]) -> anyhow::Result<()> {
        if world.step_count() != self.at {
            return Ok(());
        }
        let mut obs = IntersectionObservation::default();
        let signals = world
            .signals()
            .iter()
            .enumerate()
            .map(|(i, layout)| {
                world.observe(i, &mut obs);
                let mut queues: Queues = Vec::new();
                for (lane, o) in layout.entering.iter().zip(&obs.entering) {
                    let road = lane.lane_id.rsplit_once('_').unwrap().0.to_owned();
                    match queues.iter_mut().find(|(r, _)| *r == road) {
                        Some((_, w)) => *w += o.waiting,
                        None => queues.push((road, o.waiting)),
                    }
                }
                (world.signal_phase(i), queues)
            })
            .collect();
        self.seen = Some(signals);
        Ok(())
    }
}

#[test]
fn the_dashboard_shows_each_signals_phase_and_queues_as_the_world_has_them() {
    let Some(browser) = chromium() else { return };
    let dir = temp_dir("dashboard");
    let ui: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
    let steps = 1500;
    let mut run = fuzzylight()
        .args([
            "run",
            "--controller",
            "fixed-time",
            "--noise",
            "none",
            "--json",
        ])
        .args(["--steps", &steps.to_string(), "--pace-ms", "20"])
        .args(["--ui", &ui.to_string()])
        .arg("--log-dir")
        .arg(dir.join("logs"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("fuzzylight run");
    // A private run's dashboard needs the run's token: the launcher prints the URL with it.
    let stderr = run.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if let Some(t) = line.split_once("?token=").map(|(_, t)| t.trim().to_owned()) {
                let _ = tx.send(t);
            }
        }
    });
    let token = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the launcher prints the dashboard's URL with its token");
    // The page is up once the world serves it.
    let deadline = Instant::now() + Duration::from_secs(120);
    let with_token = |path: &str| {
        let sep = if path.contains('?') { '&' } else { '?' };
        format!("{path}{sep}token={token}")
    };
    while http_get(ui, &with_token("/api/state")).is_none_or(|a| !a.contains("\"signals\"")) {
        assert!(Instant::now() < deadline, "the dashboard never answered");
        assert!(run.try_wait().unwrap().is_none(), "the run ended early");
        std::thread::sleep(Duration::from_millis(200));
    }
    for path in ["/", "/api/state", "/api/roadnet", "/api/events"] {
        let refused = http_get(ui, path).unwrap_or_default();
        assert!(
            refused.starts_with("HTTP/1.1 401"),
            "{path} without the token: {refused:.200}"
        );
    }
    let page = http_get(ui, &with_token("/")).unwrap();
    assert!(page.contains("FuzzyLight — live signals"), "{page:.300}");
    assert!(
        !page.contains("http://") && !page.contains("https://"),
        "no CDN"
    );
    let chrome = |extra: &[&str], url: &str| {
        let out = Command::new(&browser)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
            ])
            .args(["--no-first-run", "--window-size=1500,950"])
            .arg(format!(
                "--user-data-dir={}",
                dir.join("chromium").display()
            ))
            .args(extra)
            .arg(url)
            .output()
            .expect("chromium");
        assert!(
            out.status.success(),
            "chromium failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    };
    // Live updates: the page shows the 8th snapshot the events stream sent, then freezes.
    let url = format!("http://{ui}/?token={token}&freeze_after=8");
    let dom = chrome(&["--virtual-time-budget=30000", "--dump-dom"], &url);
    let dom = String::from_utf8_lossy(&dom.stdout).into_owned();
    assert!(
        dom.contains("data-frozen=\"true\""),
        "the page took 8 live updates: {dom:.500}"
    );
    let shown = parse_rows(&dom);
    assert!(!shown.is_empty(), "no signal rows: {dom:.800}");
    let step = shown[0].0;
    assert!(step > 0 && step < steps, "a step mid-run: {step}");
    assert!(shown.iter().all(|r| r.0 == step), "one snapshot");
    let screenshot = dir.join("dashboard.png");
    chrome(
        &[
            "--virtual-time-budget=30000",
            &format!("--screenshot={}", screenshot.display()),
        ],
        &url,
    );
    assert!(std::fs::metadata(&screenshot).is_ok_and(|m| m.len() > 10_000));
    eprintln!("dashboard screenshot: {}", screenshot.display());
    let out = run.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The world at that step, from the same episode in one process.
    let scenario = Scenario::CITY1;
    let mut world = scenario.load(scenario.controlled_options(0)).unwrap();
    let config = EpisodeConfig {
        steps: step + 1,
        noise: fuzzylight_channel_sim::NoiseConfig {
            model: "none".parse().unwrap(),
            ..fuzzylight_channel_sim::NoiseConfig::default()
        },
        ..EpisodeConfig::default()
    };
    let mut truth = Truth {
        at: step,
        seen: None,
    };
    let spec = NamedStrategy::from_name("fixed-time").unwrap();
    run_episode_tapped(
        &mut world,
        &scenario.name(),
        0,
        &spec,
        &config,
        None,
        Some(&mut truth),
    )
    .unwrap();
    let want = truth.seen.expect("the episode reached the step");
    assert_eq!(shown.len(), want.len(), "one row per signal");
    let mut queued = 0;
    for (i, ((_, phase, queues), (want_phase, want_queues))) in shown.iter().zip(&want).enumerate()
    {
        assert_eq!(phase, want_phase, "signal {i}'s phase at step {step}");
        assert_eq!(queues, want_queues, "signal {i}'s queues at step {step}");
        queued += want_queues.iter().map(|q| q.1).sum::<u32>();
    }
    assert!(
        queued > 0,
        "some queue at step {step}, so the check compares numbers"
    );
}
