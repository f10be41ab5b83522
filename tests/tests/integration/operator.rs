//! The faults an operator met (issue 18, "What to build" 6): a node waiting for its router
//! says so and stops on SIGTERM/SIGINT in every state; bad files and settings exit 2 in every
//! node; `--print-config` names each value's source and reads the installed file; an
//! intersection the world does not have is an error within 10 s, and the logs name an
//! intersection by its roadnet id.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::common::{node, scratch_dir};

fn free_port() -> u16 {
    std::net::TcpListener::bind(("127.0.0.1", 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A node process whose stderr (and stdout) lines are collected as they come; killed when
/// dropped.
struct Watched {
    child: Child,
    name: String,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Watched {
    fn spawn(name: &str, command: &mut Command) -> Self {
        let mut child = command
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let lines = Arc::new(Mutex::new(Vec::new()));
        let out = child.stdout.take().unwrap();
        let err = child.stderr.take().unwrap();
        for reader in [
            Box::new(out) as Box<dyn std::io::Read + Send>,
            Box::new(err) as Box<dyn std::io::Read + Send>,
        ] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(reader).lines() {
                    let Ok(line) = line else { break };
                    lines.lock().unwrap().push(line);
                }
            });
        }
        Self {
            child,
            name: name.to_owned(),
            lines,
        }
    }

    fn text(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    /// Waits until a line satisfies `f`; panics with the output at `timeout`.
    fn wait_line(&mut self, timeout: Duration, what: &str, f: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(l) = self.lines.lock().unwrap().iter().find(|l| f(l)) {
                return l.clone();
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                // Let the reader threads drain what is left.
                std::thread::sleep(Duration::from_millis(100));
                if let Some(l) = self.lines.lock().unwrap().iter().find(|l| f(l)) {
                    return l.clone();
                }
                panic!(
                    "{}: exited ({status}) before {what}:\n{}",
                    self.name,
                    self.text()
                );
            }
            assert!(
                Instant::now() < deadline,
                "{}: no {what} within {timeout:?}:\n{}",
                self.name,
                self.text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends `signal` and waits at most `within` for the exit; its code and how long it took.
    fn stop(&mut self, signal: libc::c_int, within: Duration) -> (Option<i32>, Duration) {
        let sent = Instant::now();
        // SAFETY: kill(2) on our own child, not yet reaped.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, signal);
        }
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return (status.code(), sent.elapsed());
            }
            assert!(
                sent.elapsed() < within,
                "{}: still running {within:?} after signal {signal}:\n{}",
                self.name,
                self.text()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits at most `within` for the exit by itself; its code and the output.
    fn exit(&mut self, within: Duration) -> (Option<i32>, Duration) {
        let started = Instant::now();
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                std::thread::sleep(Duration::from_millis(100));
                return (status.code(), started.elapsed());
            }
            assert!(
                started.elapsed() < within,
                "{}: still running after {within:?}:\n{}",
                self.name,
                self.text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Watched {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The world of City1 (4 intersections) as the router on `port` of `scope`, waiting for its
/// nodes far longer than a test takes.
fn world(scope: &str, port: u16) -> Watched {
    let mut command = node("sim-world");
    command
        .args(["--scope", scope, "--log-json"])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--set", "start.timeout_ms=600000"]);
    let mut w = Watched::spawn("sim-world", &mut command);
    w.wait_line(Duration::from_secs(60), "serving event", |l| {
        l.contains("\"event\":\"serving\"")
    });
    w
}

/// A client node `name` of `scope` connecting to `port`, JSON logs.
fn client(name: &str, scope: &str, port: u16) -> Command {
    let mut command = node(name);
    command
        .args(["--scope", scope, "--log-json"])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--set", "zenoh.mode=client"]);
    command
}

#[test]
fn a_node_waiting_for_an_unreachable_router_says_so_and_stops_within_2_s() {
    // Issue 18: with `connect_timeout_ms = -1` (the shipped configs) and no router, a node
    // logged nothing and outlived SIGTERM by 10 minutes.
    for (name, extra, signal) in [
        ("sensor-node", &["--intersections", "0"][..], libc::SIGTERM),
        (
            "controller-node",
            &["--intersections", "0"][..],
            libc::SIGINT,
        ),
        ("channel-sim", &[][..], libc::SIGTERM),
    ] {
        let port = free_port();
        let address = format!("tcp/127.0.0.1:{port}");
        let mut command = client(name, "nobody-here", port);
        command
            .args(extra)
            .args(["--set", "zenoh.connect_timeout_ms=-1"]);
        let mut n = Watched::spawn(name, &mut command);
        let line = n.wait_line(Duration::from_secs(5), "waiting notice", |l| {
            l.contains("waiting for the zenoh router")
        });
        assert!(line.contains(&address), "{name}: {line}");
        let (code, took) = n.stop(signal, Duration::from_secs(2));
        assert_eq!(code, Some(0), "{name}: {}", n.text());
        assert!(took < Duration::from_secs(2), "{name}: {took:?}");
        assert!(
            n.text()
                .contains("stopped while waiting for the zenoh router"),
            "{name}: {}",
            n.text()
        );
    }
}

#[test]
fn a_node_stops_within_2_s_waiting_for_the_world_for_a_handshake_and_serving() {
    let (scope, port) = ("ops-states", free_port());
    let mut w = world(scope, port);
    // Serving: intersection 0's controller (its handshake queryable is up).
    let mut serving = Watched::spawn(
        "controller-node 0",
        client("controller-node", scope, port).args([
            "--intersections",
            "0",
            "--strategy",
            "max-pressure",
        ]),
    );
    let fetched = serving.wait_line(Duration::from_secs(30), "layout fetched", |l| {
        l.contains("layout fetched")
    });
    // The logs name the intersection by index and roadnet id.
    let v: serde_json::Value = serde_json::from_str(&fetched).unwrap();
    assert_eq!(v["fields"]["intersection"], 0, "{fetched}");
    assert_eq!(v["fields"]["roadnet_id"], "intersection_1_1", "{fetched}");
    // Every later line of that intersection's task carries both in its span.
    let ready = serving.wait_line(Duration::from_secs(30), "controller ready", |l| {
        l.contains("controller ready")
    });
    let v: serde_json::Value = serde_json::from_str(&ready).unwrap();
    assert_eq!(v["span"]["intersection"], 0, "{ready}");
    assert_eq!(v["span"]["roadnet_id"], "intersection_1_1", "{ready}");
    // Waiting for a handshake: intersection 1's sensor, whose controller is not there.
    let mut handshaking = Watched::spawn(
        "sensor-node 1",
        client("sensor-node", scope, port).args(["--intersections", "1"]),
    );
    let line = handshaking.wait_line(Duration::from_secs(30), "layout fetched", |l| {
        l.contains("layout fetched")
    });
    assert!(line.contains("intersection_1_2"), "{line}");
    // Waiting for the world: a controller of a scope no world serves.
    let mut worldless = Watched::spawn(
        "controller-node elsewhere",
        client("controller-node", "no-world-here", port).args(["--intersections", "0"]),
    );
    worldless.wait_line(Duration::from_secs(30), "session open", |l| {
        l.contains("zenoh session open")
    });
    std::thread::sleep(Duration::from_millis(500));
    for (n, signal) in [
        (&mut worldless, libc::SIGTERM),
        (&mut handshaking, libc::SIGINT),
        (&mut serving, libc::SIGTERM),
    ] {
        let (code, took) = n.stop(signal, Duration::from_secs(2));
        assert_eq!(code, Some(0), "{}: {}", n.name, n.text());
        assert!(took < Duration::from_secs(2), "{}: {took:?}", n.name);
    }
    let (code, _) = w.stop(libc::SIGTERM, Duration::from_secs(2));
    assert!(code.is_some(), "{}", w.text());
}

#[test]
fn an_intersection_the_world_does_not_have_is_an_error_within_10_s() {
    // Issue 18: `--intersections 7` on a world of 4 waited in silence for 10 minutes.
    let (scope, port) = ("ops-missing", free_port());
    let _w = world(scope, port);
    let mut c = Watched::spawn(
        "controller-node 7",
        client("controller-node", scope, port)
            .args(["--intersections", "7", "--strategy", "max-pressure"])
            .args(["--set", "layout_timeout_ms=600000"]),
    );
    let (code, took) = c.exit(Duration::from_secs(10));
    let text = c.text();
    assert_eq!(code, Some(2), "{text}");
    assert!(took < Duration::from_secs(10), "{took:?}");
    for named in [
        "intersection 7 is not in this world",
        "4 signalised intersections",
        "0 = intersection_1_1",
    ] {
        assert!(text.contains(named), "{named:?} in {text}");
    }
    // A model directory the controller cannot load is bad input too: exit 2, named.
    let mut c = Watched::spawn(
        "controller-node 0",
        client("controller-node", scope, port)
            .args(["--intersections", "0", "--strategy", "fuzzylight"])
            .args(["--set", "model=\"/nonexistent/model-dir\""]),
    );
    let (code, _) = c.exit(Duration::from_secs(30));
    assert_eq!(code, Some(2), "{}", c.text());
    assert!(c.text().contains("/nonexistent/model-dir"), "{}", c.text());
}

/// A pre-shared key file of mode 644 in a fresh directory.
fn loose_key_dir(name: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let dir = crate::common::key_dir(name);
    let key = dir.join("0.key");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    dir
}

#[test]
fn every_node_exits_2_for_files_and_settings_it_cannot_use() {
    // TLS files that are not there: every node refuses them naming the file, exit 2 (they
    // exited 1, so the units restarted them into the same failure).
    let port = free_port();
    let tls = [
        "--set",
        "zenoh.tls.ca=\"/nonexistent/tls/ca.pem\"",
        "--set",
        "zenoh.tls.cert=\"/nonexistent/tls/node.pem\"",
        "--set",
        "zenoh.tls.key=\"/nonexistent/tls/node.key\"",
    ];
    let endpoint = format!("quic/127.0.0.1:{port}");
    for (name, extra) in [
        ("sim-world", vec!["--listen", &endpoint]),
        (
            "sensor-node",
            vec!["--intersections", "0", "--connect", &endpoint],
        ),
        (
            "controller-node",
            vec!["--intersections", "0", "--connect", &endpoint],
        ),
        ("channel-sim", vec!["--connect", &endpoint]),
    ] {
        let out = node(name)
            .args(&extra)
            .args(tls)
            .args(["--set", "zenoh.connect_timeout_ms=1000"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
        assert!(
            stderr.contains("/nonexistent/tls/ca.pem"),
            "{name}: {stderr}"
        );
    }
    // A pre-shared key others may read: the channel (which relayed such a pair unkeyed, with
    // a warning) refuses it at start, exit 2, naming the file.
    let keys = loose_key_dir("ops-channel");
    let (scope, port) = ("ops-channel-key", free_port());
    let _w = world(scope, port);
    let mut c = Watched::spawn(
        "channel-sim",
        client("channel-sim", scope, port)
            .args(["--set", "intersections=[0]"])
            .arg("--set")
            .arg(format!("key_dir=\"{}\"", keys.display())),
    );
    let (code, _) = c.exit(Duration::from_secs(30));
    assert_eq!(code, Some(2), "{}", c.text());
    assert!(
        c.text().contains("0.key") && c.text().contains("chmod 600"),
        "{}",
        c.text()
    );
}

#[test]
fn print_config_reads_the_installed_file_and_env_files_and_names_each_source() {
    // Issue 18: `controller-node --print-config` printed the built-in defaults; the /etc file
    // was read only when the unit's variable was set.
    let dir = scratch_dir("ops-print-config");
    let file = dir.join("controller-node.toml");
    std::fs::write(
        &file,
        "strategy = \"fixed-time\"\n[fallback]\nstale_after_s = 4.5\n",
    )
    .unwrap();
    let env = dir.join("fuzzylight.env");
    std::fs::write(&env, "# all units\nFUZZYLIGHT_CONTROLLER__SCOPE=city9\n").unwrap();
    let unit_env = dir.join("controller-node@3.env");
    std::fs::write(
        &unit_env,
        "FUZZYLIGHT_CONTROLLER__FALLBACK__STALE_AFTER_S=5.0\n",
    )
    .unwrap();
    let out = node("controller-node")
        .args(["--intersections", "3", "--print-config"])
        .arg("--env-file")
        .arg(&env)
        .arg("--env-file")
        .arg(format!("{}", unit_env.display()))
        .arg(format!("--env-file=-{}", dir.join("absent.env").display()))
        .env("FUZZYLIGHT_CONFIG_DIR", &dir)
        .env_remove("FUZZYLIGHT_CONTROLLER_CONFIG")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let from_file = format!("# file {}", file.display());
    for line in [
        format!("strategy = \"fixed-time\"  {from_file}"),
        "scope = \"city9\"  # env FUZZYLIGHT_CONTROLLER__SCOPE".to_owned(),
        "intersections = [3]  # --intersections".to_owned(),
        "stale_after_s = 5.0  # env FUZZYLIGHT_CONTROLLER__FALLBACK__STALE_AFTER_S".to_owned(),
        "mode = \"lockstep\"  # default".to_owned(),
    ] {
        assert!(stdout.lines().any(|l| l == line), "{line:?} in\n{stdout}");
    }
    // What it printed is a config the node loads back to the same.
    let printed = dir.join("printed.toml");
    std::fs::write(&printed, stdout.as_bytes()).unwrap();
    let again = node("controller-node")
        .args(["--print-config", "--config"])
        .arg(&printed)
        .env("FUZZYLIGHT_CONFIG_DIR", Path::new("/nonexistent"))
        .output()
        .unwrap();
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let strip = |t: &str| -> Vec<String> {
        t.lines()
            .map(|l| l.split("  # ").next().unwrap_or("").to_owned())
            .collect()
    };
    assert_eq!(
        strip(&String::from_utf8_lossy(&again.stdout)),
        strip(&stdout)
    );
    // A missing env file (without `-`) is a refused configuration naming it.
    let out = node("controller-node")
        .args([
            "--print-config",
            "--env-file",
            "/nonexistent/controller.env",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/controller.env"));
}
