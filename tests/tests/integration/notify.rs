//! The nodes speak systemd's notification protocol (`Type=notify` units): each test owns a
//! unix datagram socket, starts a node with `NOTIFY_SOCKET` pointing at it (and
//! `WATCHDOG_USEC` set, as systemd does for `WatchdogSec=`), and reads what the node sends.
//! Every wait has a deadline; nothing sleeps to synchronise.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{node, scratch_dir};

/// The socket a service manager would own.
struct Manager {
    socket: UnixDatagram,
    path: PathBuf,
    /// Every message received, with its arrival time.
    received: Vec<(Instant, String)>,
}

impl Manager {
    fn new(dir: &Path, name: &str) -> Self {
        let path = dir.join(format!("{name}.sock"));
        let socket = UnixDatagram::bind(&path).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        Self {
            socket,
            path,
            received: Vec::new(),
        }
    }

    /// Receives one datagram if one comes within the read timeout.
    fn poll(&mut self) -> Option<String> {
        let mut buf = [0u8; 4096];
        match self.socket.recv(&mut buf) {
            Ok(n) => {
                let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                self.received.push((Instant::now(), text.clone()));
                Some(text)
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            Err(e) => panic!("notify socket: {e}"),
        }
    }

    /// Waits for a message with a line equal to `line`; panics at the deadline, naming what
    /// did arrive.
    fn wait_for(&mut self, line: &str, timeout: Duration, child: &mut Child) -> Instant {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(msg) = self.poll()
                && msg.lines().any(|l| l == line)
            {
                return Instant::now();
            }
            if let Ok(Some(status)) = child.try_wait() {
                panic!(
                    "the node exited ({status}) before sending {line}; received {:?}",
                    self.received
                );
            }
        }
        panic!("no {line} within {timeout:?}; received {:?}", self.received);
    }

    /// Receives every datagram already queued, without waiting; returns them.
    fn drain(&mut self) -> Vec<String> {
        self.socket.set_nonblocking(true).unwrap();
        let mut out = Vec::new();
        while let Some(msg) = self.poll() {
            out.push(msg);
        }
        self.socket.set_nonblocking(false).unwrap();
        out
    }

    /// [`Self::wait_for`] `line`, draining `other`'s socket meanwhile; also returns what
    /// `other` received before this socket had `line` for certain: messages drained from
    /// `other` while this socket, checked right after, still had no `line` (a datagram is in
    /// its receiver's queue when its send returns, so those were sent before `line` was).
    fn wait_for_first(
        &mut self,
        line: &str,
        timeout: Duration,
        child: &mut Child,
        other: &mut Manager,
    ) -> (Instant, Vec<String>) {
        let has = |msgs: &[String]| msgs.iter().any(|m| m.lines().any(|l| l == line));
        let deadline = Instant::now() + timeout;
        let mut before = Vec::new();
        while Instant::now() < deadline {
            let theirs = other.drain();
            if has(&self.drain()) {
                return (Instant::now(), before);
            }
            before.extend(theirs);
            // Wait a little for this socket (its read timeout) rather than spin.
            if self.poll().is_some_and(|m| has(&[m])) {
                return (Instant::now(), before);
            }
            if let Ok(Some(status)) = child.try_wait() {
                panic!(
                    "the node exited ({status}) before sending {line}; received {:?}",
                    self.received
                );
            }
        }
        panic!("no {line} within {timeout:?}; received {:?}", self.received);
    }

    /// Messages received so far that contain `line`.
    fn count(&self, line: &str) -> usize {
        self.received
            .iter()
            .filter(|(_, m)| m.lines().any(|l| l == line))
            .count()
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind(("127.0.0.1", 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn terminate(child: &Child) {
    // SAFETY: kill(2) on our own child, not yet reaped.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
}

/// Waits for the child to exit, killing it at the deadline.
fn reap(child: &mut Child, timeout: Duration) -> Option<std::process::ExitStatus> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::yield_now();
        std::thread::park_timeout(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    None
}

struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `command` without stdin and with its output discarded, as systemd would with a
/// journal nobody reads here; the child is killed when the test ends, however it ends.
fn spawn_quiet(command: &mut Command) -> KillOnDrop {
    let child = command
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    KillOnDrop(child)
}

/// The world node serving `scope` on 127.0.0.1:`port` (tcp/), notifying `manager`, with a
/// start timeout long enough that it waits for its nodes as long as a test may take.
fn world_node(scope: &str, port: u16, manager: &Manager) -> Command {
    let mut command = node("sim-world");
    command
        .args(["--scope", scope])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--set", "start.timeout_ms=600000"])
        .env("NOTIFY_SOCKET", &manager.path);
    command
}

/// The exit code of `sim-world --healthcheck` on the heartbeat file `health`.
fn healthcheck(health: &Path) -> Option<i32> {
    node("sim-world")
        .arg("--healthcheck")
        .env("FUZZYLIGHT_HEALTH_FILE", health)
        .output()
        .unwrap()
        .status
        .code()
}

#[test]
fn a_node_sends_ready_when_serving_then_watchdog_pings_at_half_the_period_then_stopping() {
    let dir = scratch_dir("notify-world");
    let mut manager = Manager::new(&dir, "world");
    let health = dir.join("health");
    let port = free_port();
    let scope = format!("notify-{}", std::process::id());
    // A controller started first cannot be ready before the world serves its layout.
    let mut controller_manager = Manager::new(&dir, "controller");
    let mut controller = spawn_quiet(
        node("controller-node")
            .args(["--scope", &scope, "--intersections", "0"])
            .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
            .env("NOTIFY_SOCKET", &controller_manager.path)
            .env_remove("WATCHDOG_USEC"),
    );
    let mut world = spawn_quiet(
        world_node(&scope, port, &manager)
            .env("WATCHDOG_USEC", "300000")
            .env("FUZZYLIGHT_HEALTH_FILE", &health),
    );

    // Watch the controller's socket until the world is READY: what it sent before then.
    let (ready_at, controller_before) = manager.wait_for_first(
        "READY=1",
        Duration::from_secs(60),
        &mut world.0,
        &mut controller_manager,
    );
    // READY means serving: the router accepts connections and the heartbeat file is there.
    std::net::TcpStream::connect_timeout(
        &std::net::SocketAddr::from(([127, 0, 0, 1], port)),
        Duration::from_secs(5),
    )
    .expect("the world's zenoh port accepts connections once READY is sent");
    assert!(health.exists(), "heartbeat file written at READY");
    assert_eq!(
        healthcheck(&health),
        Some(0),
        "--healthcheck of a ready node"
    );
    let ready_msg = manager
        .received
        .iter()
        .find(|(_, m)| m.lines().any(|l| l == "READY=1"))
        .map(|(_, m)| m.clone())
        .unwrap();
    assert!(
        ready_msg.contains("STATUS=world serving 4 intersections"),
        "{ready_msg:?}"
    );

    // The controller: READY only after the world's (it needs the layout), none before.
    assert!(
        !controller_before
            .iter()
            .any(|m| m.lines().any(|l| l == "READY=1")),
        "the controller was ready before the world served: {:?}",
        controller_manager.received
    );
    controller_manager.wait_for("READY=1", Duration::from_secs(60), &mut controller.0);
    assert_eq!(
        controller_manager.count("WATCHDOG=1"),
        0,
        "no WATCHDOG_USEC, no pings"
    );

    // Watchdog pings after READY: about 150 ms apart (half of 300 ms). Pings queued while
    // the test looked at the controller arrive in a burst: drain them first, then time six.
    while manager.poll().is_some() {}
    let queued = manager.count("WATCHDOG=1");
    assert!(queued >= 1, "pings since READY: {:?}", manager.received);
    let mut pings = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while pings.len() < 6 && Instant::now() < deadline {
        if let Some(msg) = manager.poll()
            && msg.lines().any(|l| l == "WATCHDOG=1")
        {
            pings.push(Instant::now());
        }
    }
    assert!(
        pings.len() >= 6,
        "{} watchdog pings within 10 s of READY: {:?}",
        pings.len(),
        manager.received
    );
    assert!(pings[0] > ready_at);
    let gaps: Vec<f64> = pings
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect();
    let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
    assert!(
        (0.10..0.25).contains(&mean),
        "mean gap between pings {mean:.3} s (expected ~0.15 s, under the 0.3 s period): {gaps:?}"
    );

    // SIGTERM: STOPPING=1, the heartbeat file goes, the process ends.
    terminate(&world.0);
    manager.wait_for("STOPPING=1", Duration::from_secs(20), &mut world.0);
    assert!(
        reap(&mut world.0, Duration::from_secs(20)).is_some(),
        "the world did not exit after SIGTERM"
    );
    assert!(!health.exists(), "heartbeat file removed at shutdown");
    assert_eq!(healthcheck(&health), Some(1), "a stopped node is unhealthy");
    terminate(&controller.0);
    controller_manager.wait_for("STOPPING=1", Duration::from_secs(20), &mut controller.0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_watchdog_meant_for_another_process_is_ignored() {
    // systemd sets WATCHDOG_PID to the main process; a child that inherits the variables must
    // not ping (sd_watchdog_enabled semantics).
    let dir = scratch_dir("notify-pid");
    let mut manager = Manager::new(&dir, "world");
    let scope = format!("notify-pid-{}", std::process::id());
    let mut world = spawn_quiet(
        world_node(&scope, free_port(), &manager)
            .env("WATCHDOG_USEC", "100000")
            .env("WATCHDOG_PID", "1"),
    );
    manager.wait_for("READY=1", Duration::from_secs(60), &mut world.0);
    // An enabled watchdog pings at once (the first tick of its timer), so by READY a ping
    // would have come.
    terminate(&world.0);
    manager.wait_for("STOPPING=1", Duration::from_secs(20), &mut world.0);
    assert_eq!(manager.count("WATCHDOG=1"), 0, "{:?}", manager.received);
    let _ = std::fs::remove_dir_all(&dir);
}
