//! Security issue (#20), items 6 and 7: the launcher owns its children — SIGTERM to
//! `fuzzylight run` stops every node it started and removes its directory, and the nodes die
//! with a launcher that is killed outright; `run --tls` puts no CA private key on disk; and the
//! numeric arguments that used to panic or run unbounded are refused with exit 2, naming the
//! flag.

use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use crate::util::{assert_stderr_has, fuzzylight, run, run_ok, temp_dir, text};

/// The pids whose parent is `parent` (from /proc), and whether each is a zombie.
fn children_of(parent: u32) -> Vec<(u32, bool)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: comm may hold spaces; the fields follow the last ')'.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        if fields.get(1).and_then(|p| p.parse::<u32>().ok()) == Some(parent) {
            out.push((pid, fields[0] == "Z"));
        }
    }
    out
}

/// Alive (not a zombie, not gone).
fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, r)| r.split_whitespace().next())
            .is_some_and(|state| state != "Z"),
        Err(_) => false,
    }
}

/// A long, paced City1 run (ten node processes) with its temporary directory in `tmp`.
fn long_run(tmp: &Path) -> Child {
    fuzzylight()
        .args(["run", "--controller", "max-pressure", "--noise", "none"])
        .args(["--steps", "3600", "--pace-ms", "20", "--json"])
        .env("RAYON_NUM_THREADS", "1")
        .env("TMPDIR", tmp)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits (60 s at most) until `launcher` has started its ten nodes; returns their pids.
fn nodes_of(launcher: &mut Child) -> Vec<u32> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let nodes: Vec<u32> = children_of(launcher.id())
            .into_iter()
            .filter(|(_, zombie)| !zombie)
            .map(|(pid, _)| pid)
            .collect();
        if nodes.len() >= 10 {
            return nodes;
        }
        assert!(
            launcher.try_wait().unwrap().is_none(),
            "the launcher ended before starting its nodes"
        );
        assert!(Instant::now() < deadline, "nodes started: {nodes:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) on a child this test spawned and has not reaped.
    assert_eq!(unsafe { libc::kill(pid as libc::pid_t, sig) }, 0);
}

/// Waits until none of `pids` is alive; returns how long that took.
fn all_gone(pids: &[u32], within: Duration) -> Duration {
    let start = Instant::now();
    while pids.iter().any(|&p| alive(p)) {
        let left: Vec<u32> = pids.iter().copied().filter(|&p| alive(p)).collect();
        assert!(start.elapsed() < within, "still running: {left:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    start.elapsed()
}

fn run_dirs(tmp: &Path) -> Vec<String> {
    std::fs::read_dir(tmp)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("fuzzylight-run-"))
        .collect()
}

#[test]
fn sigterm_to_run_stops_every_node_and_removes_its_directory() {
    let tmp = temp_dir("sigterm-run");
    let mut launcher = long_run(&tmp);
    let nodes = nodes_of(&mut launcher);
    assert_eq!(run_dirs(&tmp).len(), 1, "the run's directory while it runs");
    signal(launcher.id(), libc::SIGTERM);
    let out = {
        let deadline = Instant::now() + Duration::from_secs(30);
        while launcher.try_wait().unwrap().is_none() {
            assert!(Instant::now() < deadline, "the launcher did not stop");
            std::thread::sleep(Duration::from_millis(20));
        }
        launcher.wait_with_output().unwrap()
    };
    assert_eq!(out.status.code(), Some(128 + libc::SIGTERM), "{out:?}");
    assert!(
        text(&out.stderr).contains("stopped by SIGTERM"),
        "{}",
        text(&out.stderr)
    );
    // The launcher reaped them before it exited.
    all_gone(&nodes, Duration::from_secs(1));
    assert_eq!(run_dirs(&tmp), Vec::<String>::new());
}

#[test]
fn the_nodes_die_with_a_launcher_killed_outright() {
    let tmp = temp_dir("sigkill-run");
    let mut launcher = long_run(&tmp);
    let nodes = nodes_of(&mut launcher);
    signal(launcher.id(), libc::SIGKILL);
    let _ = launcher.wait();
    // PR_SET_PDEATHSIG gives each node SIGTERM; a node stops within 2 s of it.
    let took = all_gone(&nodes, Duration::from_secs(10));
    eprintln!("the nodes were gone {took:?} after the launcher");
}

/// The shared-memory segments (prefix `flrun<pid>x`) and iceoryx2 roots (`/tmp/flrun<pid>x…`)
/// of the runs `launcher` started.
fn segments_of(launcher: u32) -> Vec<std::path::PathBuf> {
    let marker = format!("flrun{launcher}x");
    let mut out: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .chain(std::fs::read_dir("/tmp").unwrap())
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&marker))
        .map(|e| e.path())
        .collect();
    out.sort();
    out
}

#[test]
fn the_shared_memory_of_a_killed_run_is_removed_at_the_next_start() {
    let tmp = temp_dir("killed-run-memory");
    let mut launcher = long_run(&tmp);
    let pid = launcher.id();
    let nodes = nodes_of(&mut launcher);
    // The run's root, the world's feeds and the four sensors' readers are up once a step has run.
    let deadline = Instant::now() + Duration::from_secs(60);
    while segments_of(pid).len() < 9 {
        assert!(
            Instant::now() < deadline,
            "segments: {:?}",
            segments_of(pid)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Killed with every node so that nothing cleans up: the launcher stopped first (else it
    // would see a node die, stop the rest and clean up), then the nodes, then the launcher.
    signal(pid, libc::SIGSTOP);
    for &n in &nodes {
        signal(n, libc::SIGKILL);
    }
    signal(pid, libc::SIGKILL);
    let _ = launcher.wait();
    all_gone(&nodes, Duration::from_secs(10));
    let left = segments_of(pid);
    assert!(
        left.len() >= 9 && left.iter().any(|p| p.starts_with("/tmp")),
        "a killed run leaves its segments (else this test shows nothing): {left:?}"
    );
    // The next run's start removes them: their launcher is gone.
    let out = run_ok(
        fuzzylight()
            .args(["run", "--controller", "max-pressure", "--noise", "none"])
            .args(["--steps", "30", "--json"])
            .env("TMPDIR", &tmp),
    );
    assert!(
        text(&out.stdout).contains("\"completed\":true"),
        "{}",
        text(&out.stdout)
    );
    let still: Vec<_> = left.iter().filter(|p| p.exists()).collect();
    assert!(
        still.is_empty(),
        "the next run left the killed run's {still:?}"
    );
    eprintln!(
        "the killed run (launcher {pid}) left {} segments in /dev/shm and its root in /tmp; the \
         next run removed them",
        left.len() - 1
    );
}

#[test]
fn a_tls_run_puts_no_ca_private_key_on_disk() {
    let logs = temp_dir("tls-run-logs");
    run_ok(
        fuzzylight()
            .args(["run", "--controller", "max-pressure", "--noise", "none"])
            .args(["--steps", "30", "--json", "--tls", "--log-dir"])
            .arg(&logs),
    );
    let tls = logs.join("tls");
    assert!(tls.join("ca.pem").is_file(), "the CA certificate is there");
    assert!(!tls.join("ca.key").exists(), "no CA private key");
    for entry in std::fs::read_dir(&tls).unwrap().flatten() {
        let text = std::fs::read_to_string(entry.path()).unwrap_or_default();
        if text.contains("PRIVATE KEY") {
            let name = entry.file_name().to_string_lossy().into_owned();
            assert!(
                name != "ca.key" && !name.starts_with("ca"),
                "{name} holds a private key of the CA"
            );
        }
    }
}

#[test]
fn numeric_arguments_out_of_range_exit_2_naming_the_flag() {
    for speed in ["0", "NaN", "-1", "inf", "1e9"] {
        let flag = format!("--speed={speed}");
        let out = run(fuzzylight().args(["run", "--mode", "realtime", &flag]));
        assert_eq!(out.status.code(), Some(2), "--speed {speed}: {out:?}");
        assert_stderr_has(&out, "--speed must be a number in (0, 1000]");
    }
    let keys = temp_dir("keygen-bound");
    let out = run(fuzzylight()
        .args(["keygen", "--intersections", "4294967295", "--out"])
        .arg(&keys));
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert_stderr_has(&out, "--intersections");
    assert_eq!(
        std::fs::read_dir(&keys).unwrap().count(),
        0,
        "no key written"
    );
    let out = run(fuzzylight()
        .args(["certs", "--intersections", "4294967295", "--out"])
        .arg(keys.join("certs")));
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    // A noise scale the channel takes but no controller can decode under: named at once,
    // in `run` as in `bench`, not after a startup timeout.
    for command in ["run", "bench"] {
        let out = run(fuzzylight().args([
            command,
            "--controller",
            "fuzzylight",
            "--noise",
            "gaussian:1e308",
            "--steps",
            "30",
        ]));
        assert_eq!(out.status.code(), Some(2), "{command}: {out:?}");
        assert_stderr_has(&out, "noise scale is too large");
    }
}
