//! Security issue (#20), item 2: the default `fuzzylight run` (no flags) is private to the user
//! who started it. Another local user — here uid/gid 65534 (`nobody`), in a child forked from
//! this test and switched to that user — cannot connect to its zenoh router (a Unix socket in
//! a directory of mode 0700), cannot open its directory, its iceoryx2 root or any of its
//! shared-memory segments, and no node of the run listens on a TCP or UDP port. The run still
//! equals the in-process one bit for bit, and leaves no shared memory behind. (A run killed
//! with its nodes leaves its segments; the next run removes them:
//! `fuzzylight-deploy`'s `hardening::the_shared_memory_of_a_killed_run_is_removed_at_the_next_start`.)
//!
//! Switching users needs root (CI runs as root); elsewhere the test says SKIPPED, and under
//! `CI=true` it fails rather than skip.

use std::collections::BTreeSet;
use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::path::PathBuf;
use std::time::Duration;

use fuzzylight_deploy::launcher::Deployment;

use crate::common::{assert_completed_safely, assert_same_metrics, episode, in_process, options};

/// The other local user.
const NOBODY: libc::uid_t = 65534;

/// Whether this process may switch to another user; `false` (and SKIPPED said) when not,
/// a failure under `CI=true`.
fn can_switch_users(test: &str) -> bool {
    // SAFETY: geteuid(2) cannot fail.
    if unsafe { libc::geteuid() } == 0 {
        return true;
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "{test}: needs root to act as a second local user (uid {NOBODY}); CI runs as root"
    );
    eprintln!("SKIPPED {test}: needs root to act as a second local user");
    false
}

/// What one attempt by the other user did: 0 on success, else the errno.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Attempt {
    /// connect(2) to a Unix socket.
    Connect,
    /// open(2) for reading (a directory: its listing).
    Read,
    /// open(2) for writing.
    Write,
}

/// Runs `attempts` as uid/gid [`NOBODY`] in a forked child; returns each one's result (0:
/// it succeeded, else the errno).
fn as_other_user(attempts: &[(Attempt, PathBuf)]) -> Vec<i32> {
    let paths: Vec<CString> = attempts
        .iter()
        .map(|(_, p)| CString::new(p.as_os_str().as_bytes()).unwrap())
        .collect();
    // sockaddr_un for each connect, built before the fork (the child allocates nothing).
    let addrs: Vec<libc::sockaddr_un> = attempts
        .iter()
        .map(|(_, p)| {
            // SAFETY: an all-zero sockaddr_un is valid.
            let mut a: libc::sockaddr_un = unsafe { std::mem::zeroed() };
            a.sun_family = libc::AF_UNIX as libc::sa_family_t;
            for (d, s) in a.sun_path.iter_mut().zip(p.as_os_str().as_bytes()) {
                *d = *s as libc::c_char;
            }
            a
        })
        .collect();
    let mut results = vec![-1i32; attempts.len()];
    let mut fds = [0i32; 2];
    // SAFETY: pipe(2) into a two-int array.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    // SAFETY: the child calls only async-signal-safe functions (setgroups, setgid, setuid,
    // socket, connect, open, close, write, _exit) on memory prepared before the fork.
    let pid = unsafe { libc::fork() };
    assert!(pid >= 0, "fork: {}", std::io::Error::last_os_error());
    if pid == 0 {
        unsafe {
            libc::close(fds[0]);
            if libc::setgroups(0, std::ptr::null()) != 0
                || libc::setgid(NOBODY) != 0
                || libc::setuid(NOBODY) != 0
            {
                libc::_exit(3);
            }
            for (i, (kind, _)) in attempts.iter().enumerate() {
                let r = match kind {
                    Attempt::Connect => {
                        let s = libc::socket(libc::AF_UNIX, libc::SOCK_STREAM, 0);
                        let r = libc::connect(
                            s,
                            (&addrs[i] as *const libc::sockaddr_un).cast(),
                            std::mem::size_of::<libc::sockaddr_un>() as libc::socklen_t,
                        );
                        libc::close(s);
                        r
                    }
                    Attempt::Read | Attempt::Write => {
                        let flags = if *kind == Attempt::Read {
                            libc::O_RDONLY
                        } else {
                            libc::O_WRONLY
                        };
                        let fd = libc::open(paths[i].as_ptr(), flags | libc::O_NONBLOCK);
                        if fd >= 0 {
                            libc::close(fd);
                            0
                        } else {
                            -1
                        }
                    }
                };
                let code: i32 = if r == 0 { 0 } else { *libc::__errno_location() };
                libc::write(fds[1], (&code as *const i32).cast(), 4);
            }
            libc::_exit(0);
        }
    }
    // SAFETY: closing our copy of the write end; reading 4-byte results; reaping the child.
    unsafe {
        libc::close(fds[1]);
        for r in results.iter_mut() {
            let mut code = 0i32;
            if libc::read(fds[0], (&mut code as *mut i32).cast(), 4) == 4 {
                *r = code;
            }
        }
        libc::close(fds[0]);
        let mut status = 0;
        libc::waitpid(pid, &mut status, 0);
        assert!(
            libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
            "the child acting as uid {NOBODY} failed to switch user (status {status})"
        );
    }
    results
}

/// The shared-memory segments of a run's prefix.
fn segments(prefix: &str) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .collect();
    out.sort();
    out
}

/// The inodes of the TCP sockets in LISTEN and of every UDP socket on this host.
fn listening_inodes() -> BTreeSet<u64> {
    let mut out = BTreeSet::new();
    for (file, listen_only) in [
        ("/proc/net/tcp", true),
        ("/proc/net/tcp6", true),
        ("/proc/net/udp", false),
        ("/proc/net/udp6", false),
    ] {
        let Ok(text) = std::fs::read_to_string(file) else {
            continue;
        };
        for line in text.lines().skip(1) {
            let cols: Vec<&str> = line.split_whitespace().collect();
            if cols.len() < 10 || (listen_only && cols[3] != "0A") {
                continue;
            }
            if let Ok(inode) = cols[9].parse() {
                out.insert(inode);
            }
        }
    }
    out
}

/// The socket inodes a process holds.
fn socket_inodes(pid: u32) -> BTreeSet<u64> {
    let mut out = BTreeSet::new();
    let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return out;
    };
    for fd in fds.flatten() {
        let Ok(target) = std::fs::read_link(fd.path()) else {
            continue;
        };
        let t = target.to_string_lossy();
        if let Some(inode) = t
            .strip_prefix("socket:[")
            .and_then(|r| r.strip_suffix(']'))
            .and_then(|n| n.parse().ok())
        {
            out.insert(inode);
        }
    }
    out
}

#[test]
fn a_second_local_user_cannot_reach_the_default_run_and_it_equals_the_in_process_run() {
    let test = "privacy::a_second_local_user_cannot_reach_the_default_run";
    if !can_switch_users(test) {
        return;
    }
    let steps = 900;
    let mut o = options(steps, "max-pressure");
    o.min_step_ms = 4.0; // long enough to look at it while it runs
    let d = Deployment::start(o).expect("deployment");
    let iso = d.isolation().clone();
    let prefix = iso.detector.prefix.clone().unwrap();
    let endpoint = d.endpoint();
    assert!(endpoint.starts_with("unixsock-stream/"), "{endpoint}");
    // Every node is up: the world's feeds and the sensors' readers exist.
    let segs = segments(&prefix);
    assert!(
        segs.iter()
            .any(|p| p.to_string_lossy().ends_with(".global_mgmt")),
        "the run's iceoryx2 segments under /dev/shm/{prefix}*: {segs:?}"
    );
    assert!(segs.len() >= 3, "{segs:?}");

    // The run's own user reaches its socket (so the refusals below are the other user's).
    std::os::unix::net::UnixStream::connect(&iso.socket).expect("the run's user connects");

    let mut attempts = vec![
        (Attempt::Connect, iso.socket.clone()),
        (Attempt::Read, d.log_dir().to_owned()),
        (Attempt::Read, iso.dir.clone()),
        (Attempt::Read, iso.detector.root.clone().unwrap()),
    ];
    for s in &segs {
        attempts.push((Attempt::Read, s.clone()));
        attempts.push((Attempt::Write, s.clone()));
    }
    let results = as_other_user(&attempts);
    for ((kind, path), errno) in attempts.iter().zip(&results) {
        assert_eq!(
            *errno,
            libc::EACCES,
            "uid {NOBODY}: {kind:?} {} gave errno {errno} (0: it succeeded), not EACCES",
            path.display()
        );
    }
    // No node listens on a TCP port or holds a UDP socket another user could reach.
    let listening = listening_inodes();
    for (role, pid) in d.child_pids() {
        let open: Vec<u64> = socket_inodes(pid)
            .intersection(&listening)
            .copied()
            .collect();
        assert!(
            open.is_empty(),
            "{role} (pid {pid}) listens on IP sockets {open:?}"
        );
    }
    eprintln!(
        "{test}: uid {NOBODY} refused (EACCES) on {} attempts: the socket, the run's and private \
         directories, the iceoryx2 root and {} segments read and write; no node listens on IP",
        attempts.len(),
        segs.len()
    );

    let report = d.finish(Duration::from_secs(300)).expect("report");
    let (reference, hash) = in_process("max-pressure", &episode(steps, "none"));
    assert_completed_safely(&report);
    assert_same_metrics(&report.world.metrics, &reference.metrics);
    assert_eq!(report.world.signals.decisions, reference.decisions);
    assert_eq!(report.world.metrics.state_hash, hash);
    assert!(
        segments(&prefix).is_empty(),
        "the run left its shared memory: {:?}",
        segments(&prefix)
    );
}
