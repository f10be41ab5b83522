//! `bench --record` and `fuzzylight replay` from the outside: a recording replays to identical
//! decisions; damaged, newer and foreign files give clear errors and partial replays, never a
//! panic; a recorder killed mid-run leaves a file that replays up to its last whole record.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

use fuzzylight_proto::PhaseIndex;
use fuzzylight_proto::recording::{Damage, Reader, RecordBody, encode_record};

use crate::util::{assert_stderr_has, fuzzylight, run, run_ok, temp_dir, text};

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/city1-gaussian1");

/// Records `steps` of `bench` under Gaussian noise s = 1 (FuzzyLight with the shipped model)
/// into `path`; returns the bench JSON.
fn record_bench(path: &Path, controller: &str, steps: u32) -> serde_json::Value {
    let mut cmd = fuzzylight();
    cmd.args(["bench", "--controller", controller, "--noise", "gaussian:1"])
        .args(["--steps", &steps.to_string(), "--json", "--record"])
        .arg(path);
    if controller.starts_with("fuzzylight") {
        cmd.args(["--model", MODEL]);
    }
    let out = run_ok(&mut cmd);
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Records `steps` of `controller` into `<dir>/<name>`: the file, the decisions taken, the
/// bytes and the offset of every frame (the header's end first).
fn recorded(
    dir: &Path,
    name: &str,
    controller: &str,
    steps: u32,
) -> (PathBuf, usize, Vec<u8>, Vec<u64>) {
    let file = dir.join(name);
    let bench = record_bench(&file, controller, steps);
    let decisions = bench["decisions"].as_u64().unwrap() as usize;
    let bytes = std::fs::read(&file).unwrap();
    let frames = Reader::open(&bytes)
        .unwrap()
        .map(|r| r.unwrap().0)
        .collect();
    (file, decisions, bytes, frames)
}

fn replay(path: &Path, extra: &[&str]) -> Output {
    run(fuzzylight()
        .arg("replay")
        .arg(path)
        .args(["--as-fast-as-possible", "--compare"])
        .args(extra))
}

/// Lines of replayed decisions that equal the recorded ones, and lines that differ.
fn decision_lines(out: &Output) -> (usize, usize) {
    let stdout = text(&out.stdout);
    let equal = stdout.lines().filter(|l| l.ends_with("= recorded")).count();
    let differ = stdout.lines().filter(|l| l.contains("DIFFERS")).count();
    (equal, differ)
}

/// Replays `path`, which must be refused (exit 2, no panic) saying `needle`.
fn assert_refused(path: &Path, needle: &str) -> Output {
    let out = replay(path, &[]);
    assert_no_panic(&out);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert_stderr_has(&out, needle);
    out
}

fn assert_no_panic(out: &Output) {
    let stderr = text(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_ne!(out.status.code(), Some(101), "{stderr}");
    assert!(out.status.code().is_some(), "killed by a signal: {stderr}");
}

#[test]
fn a_fuzzylight_bench_recording_replays_to_identical_decisions() {
    let dir = temp_dir("rec-fl");
    let (file, decisions, _, _) = recorded(&dir, "fl.rec", "fuzzylight", 900);
    assert!(decisions > 50, "{decisions} decisions");
    // The recorded y, straight into fresh controllers.
    let out = replay(&file, &[]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(decision_lines(&out), (decisions, 0));
    assert_stderr_has(&out, "identical");
    // The recorded detections, through a fresh sensor and the same keyed link noise.
    let out = replay(&file, &["--from", "detections"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(decision_lines(&out), (decisions, 0));
    // One intersection alone decides as it did among the others.
    let out = replay(&file, &["--intersection", "2"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let (equal, differ) = decision_lines(&out);
    assert!(
        equal > 10 && equal < decisions && differ == 0,
        "{equal} {differ}"
    );
    assert!(text(&out.stdout).lines().all(|l| l.contains(" #2 ")));
}

#[test]
fn a_baseline_bench_recording_replays_to_identical_decisions() {
    let dir = temp_dir("rec-mp");
    let (file, decisions, _, _) = recorded(&dir, "mp.rec", "max-pressure", 900);
    let out = replay(&file, &[]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(decision_lines(&out), (decisions, 0));
}

#[test]
fn a_changed_decision_is_reported_as_the_first_difference_with_exit_1() {
    let dir = temp_dir("rec-diff");
    let file = dir.join("mp.rec");
    record_bench(&file, "max-pressure", 600);
    let bytes = std::fs::read(&file).unwrap();
    // Rewrite the 20th decision that requests a phase, with another phase (a valid frame).
    let items: Vec<_> = Reader::open(&bytes).unwrap().map(Result::unwrap).collect();
    let (k, step) = items
        .iter()
        .enumerate()
        .filter_map(|(k, (_, r))| match &r.body {
            RecordBody::Decision(d) if d.request.is_some() => Some((k, r.step)),
            _ => None,
        })
        .nth(20)
        .unwrap();
    let (offset, record) = &items[k];
    let next = items[k + 1].0;
    let mut changed = record.clone();
    if let RecordBody::Decision(d) = &mut changed.body {
        let r = d.request.as_mut().unwrap();
        r.phase = PhaseIndex(r.phase.0 % 4 + 1);
    }
    let mut damaged = bytes[..*offset as usize].to_vec();
    damaged.extend(encode_record(&changed));
    damaged.extend(&bytes[next as usize..]);
    let changed_file = dir.join("changed.rec");
    std::fs::write(&changed_file, &damaged).unwrap();
    let out = replay(&changed_file, &["--quiet"]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("DIFFERS"), "{stderr}");
    assert!(stderr.contains(&format!("at step {step} ")), "{stderr}");
    assert!(stderr.contains(&format!("byte {offset}")), "{stderr}");
    // Without --compare the replay just prints its decisions.
    let out = run(fuzzylight()
        .arg("replay")
        .arg(&changed_file)
        .arg("--as-fast-as-possible"));
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
}

#[test]
fn truncated_files_replay_up_to_the_cut_and_say_where() {
    let dir = temp_dir("rec-trunc");
    let (_, decisions, bytes, frames) = recorded(&dir, "fl.rec", "fuzzylight", 600);
    let header_end = frames[0] as usize;
    // Cuts inside the header: could not replay (exit 2), saying so.
    for cut in [0, 5, 9, header_end / 2, header_end - 1] {
        let f = dir.join(format!("h{cut}.rec"));
        std::fs::write(&f, &bytes[..cut]).unwrap();
        let out = replay(&f, &["--quiet"]);
        assert_no_panic(&out);
        assert_eq!(
            out.status.code(),
            Some(2),
            "cut {cut}: {}",
            text(&out.stderr)
        );
        let stderr = text(&out.stderr);
        assert!(stderr.contains("truncated"), "cut {cut}: {stderr}");
    }
    // Cuts inside records: the whole records before replay identically, then exit 3 with the
    // offset of the cut frame; cuts at frame boundaries replay cleanly (no end record).
    let mut seen_partial = 0;
    for i in (1..frames.len()).step_by(frames.len() / 25) {
        for cut in [
            frames[i] as usize,
            frames[i] as usize + 7,
            frames[i] as usize + 20,
        ] {
            let f = dir.join(format!("c{cut}.rec"));
            std::fs::write(&f, &bytes[..cut]).unwrap();
            let out = replay(&f, &[]);
            assert_no_panic(&out);
            let stderr = text(&out.stderr);
            let (equal, differ) = decision_lines(&out);
            assert_eq!(differ, 0, "cut {cut}: {stderr}");
            assert!(equal < decisions);
            if cut == frames[i] as usize {
                assert_eq!(out.status.code(), Some(0), "cut {cut}: {stderr}");
                assert!(stderr.contains("no end record"), "cut {cut}: {stderr}");
            } else {
                seen_partial += 1;
                assert_eq!(out.status.code(), Some(3), "cut {cut}: {stderr}");
                assert!(stderr.contains("truncated"), "cut {cut}: {stderr}");
                assert!(
                    stderr.contains(&format!("byte {}", frames[i])),
                    "cut {cut}: {stderr}"
                );
                if i > frames.len() / 2 {
                    assert!(equal > 0, "cut {cut}: nothing replayed");
                }
            }
        }
    }
    assert!(seen_partial >= 40);
}

#[test]
fn a_flipped_byte_stops_the_replay_at_the_damaged_record() {
    let dir = temp_dir("rec-flip");
    let (_, decisions, bytes, frames) = recorded(&dir, "mp.rec", "max-pressure", 900);
    let mid = frames.len() / 2;
    for at in [
        frames[mid],
        frames[mid] + 3,
        frames[mid] + 5,
        frames[mid] + 9,
        frames[mid] + 15,
    ] {
        let mut b = bytes.clone();
        b[at as usize] ^= 0x01;
        let f = dir.join(format!("f{at}.rec"));
        std::fs::write(&f, &b).unwrap();
        let out = replay(&f, &[]);
        assert_no_panic(&out);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(3), "flip at {at}: {stderr}");
        assert!(stderr.contains("corrupt"), "flip at {at}: {stderr}");
        assert!(
            stderr.contains(&format!("byte {}", frames[mid])),
            "flip at {at}: {stderr}"
        );
        let (equal, differ) = decision_lines(&out);
        assert_eq!(differ, 0);
        assert!(equal > 0 && equal < decisions, "{equal} of {decisions}");
    }
    // A flipped byte in the header: could not replay.
    let mut b = bytes.clone();
    b[frames[0] as usize - 3] ^= 0x01;
    let f = dir.join("fh.rec");
    std::fs::write(&f, &b).unwrap();
    assert_refused(&f, "corrupt");
}

#[test]
fn newer_versions_and_foreign_files_are_refused_clearly() {
    let dir = temp_dir("rec-version");
    let file = dir.join("mp.rec");
    record_bench(&file, "max-pressure", 300);
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[8..10].copy_from_slice(&7u16.to_le_bytes());
    let newer = dir.join("newer.rec");
    std::fs::write(&newer, &bytes).unwrap();
    let out = assert_refused(&newer, "version 7 is newer");
    assert!(out.stdout.is_empty());

    let foreign = dir.join("foreign.rec");
    std::fs::write(&foreign, b"{\"not\": \"a recording\"}").unwrap();
    assert_refused(&foreign, "not a FuzzyLight recording");

    assert_refused(&dir.join("missing.rec"), "cannot read");
}

#[test]
fn a_recorder_killed_mid_run_loses_at_most_the_record_it_was_writing() {
    let dir = temp_dir("rec-kill");
    let file = dir.join("killed.rec");
    // BPDN makes the episode take seconds, so the kill lands mid-run.
    let mut child = fuzzylight()
        .args(["bench", "--controller", "fuzzylight", "--model", MODEL])
        .args([
            "--recovery",
            "bpdn",
            "--noise",
            "gaussian:1",
            "--steps",
            "3600",
        ])
        .arg("--record")
        .arg(&file)
        .env("RAYON_NUM_THREADS", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let len = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        if len > 600_000 {
            break;
        }
        assert!(Instant::now() < deadline, "the recording did not grow");
        assert!(
            child.try_wait().unwrap().is_none(),
            "bench ended before the kill"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(
        !status.success(),
        "the recorder finished before it was killed"
    );
    let out = replay(&file, &[]);
    assert_no_panic(&out);
    let stderr = text(&out.stderr);
    let (equal, differ) = decision_lines(&out);
    assert_eq!(differ, 0, "{stderr}");
    assert!(equal > 20, "{stderr}");
    // Either the kill fell between two writes (every record whole, no end record) or inside
    // one (that record cut: truncated, at the offset of the last frame).
    match out.status.code() {
        Some(0) => assert!(stderr.contains("no end record"), "{stderr}"),
        Some(3) => assert!(stderr.contains("truncated"), "{stderr}"),
        other => panic!("exit {other:?}: {stderr}"),
    }
    let bytes = std::fs::read(&file).unwrap();
    let items: Vec<_> = Reader::open(&bytes).unwrap().collect();
    let whole: Vec<_> = items.iter().filter_map(|r| r.as_ref().ok()).collect();
    let last_end = whole
        .last()
        .map(|(o, r)| *o as usize + encode_record(r).len())
        .unwrap();
    match items.last() {
        Some(Err(Damage::Truncated {
            offset, need, have, ..
        })) => {
            // One partial frame after the last whole record, nothing else.
            assert_eq!(*offset as usize, last_end);
            assert!(have < need);
            assert_eq!(bytes.len(), last_end + *have as usize);
        }
        Some(Err(other)) => panic!("a killed recorder left damage other than a cut: {other}"),
        _ => assert_eq!(bytes.len(), last_end),
    }
}

#[test]
fn speed_paces_the_replay_by_simulated_time() {
    let dir = temp_dir("rec-speed");
    let file = dir.join("mp.rec");
    record_bench(&file, "max-pressure", 300);
    // The decisions span steps 0..=285: at 1000 simulated seconds per second that is at least
    // 0.285 s of wall time; as fast as possible it is not paced at all.
    let started = Instant::now();
    let out = run(fuzzylight().arg("replay").arg(&file).args([
        "--speed",
        "1000",
        "--compare",
        "--quiet",
    ]));
    let paced = started.elapsed();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(paced >= Duration::from_millis(285), "{paced:?}");
    let out = run(fuzzylight().arg("replay").arg(&file).args(["--speed", "0"]));
    assert_eq!(out.status.code(), Some(2));
    assert_stderr_has(&out, "--speed");
}

#[test]
fn run_refuses_to_record_a_realtime_run() {
    let out = run(fuzzylight().args(["run", "--mode", "realtime", "--record", "/tmp/never.rec"]));
    assert_eq!(out.status.code(), Some(2));
    assert_stderr_has(&out, "lockstep runs only");
}

/// Issue 18, Done when 5: a keyed deployment (`run --key-dir K --record F`) is recorded as
/// what its controllers accepted after authentication, and `replay F --compare` under fresh
/// keys gives identical decisions; the file holds none of the keys.
#[test]
fn a_keyed_run_is_recorded_without_its_keys_and_replays_to_identical_decisions() {
    let dir = temp_dir("keyed-run-record");
    let keys = dir.join("keys");
    run_ok(
        fuzzylight()
            .args(["keygen", "--intersections", "4", "--out"])
            .arg(&keys),
    );
    for (controller, noise, steps, from) in [
        ("max-pressure", "gaussian:1", "300", None),
        ("fuzzylight", "none", "300", Some("detections")),
    ] {
        let file = dir.join(format!("{controller}.rec"));
        let out = run_ok(
            fuzzylight()
                .args(["run", "--controller", controller, "--noise", noise])
                .args(["--steps", steps, "--json", "--key-dir"])
                .arg(&keys)
                .arg("--record")
                .arg(&file)
                .env("RAYON_NUM_THREADS", "1"),
        );
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let applied = report["decisions"].as_u64().unwrap();
        assert!(applied > 10, "{controller}: {report}");

        // No key, as bytes or as the hex of the key files, is in the recording.
        let bytes = std::fs::read(&file).unwrap();
        for i in 0..4 {
            let hex = std::fs::read_to_string(keys.join(format!("{i}.key"))).unwrap();
            let hex = hex.trim();
            let raw: Vec<u8> = (0..hex.len() / 2)
                .map(|k| u8::from_str_radix(&hex[2 * k..2 * k + 2], 16).unwrap())
                .collect();
            assert_eq!(raw.len(), 32);
            assert!(!bytes.windows(32).any(|w| w == raw), "key {i} in the file");
            assert!(!text(&bytes).contains(hex), "key {i} (hex) in the file");
        }
        // What it holds is plain: opened after authentication.
        let records: Vec<_> = Reader::open(&bytes)
            .unwrap()
            .map(|r| r.unwrap().1)
            .collect();
        let requests = records
            .iter()
            .filter(|r| matches!(&r.body, RecordBody::Decision(d) if d.request.is_some()))
            .count() as u64;
        assert_eq!(requests, applied, "{controller}");
        assert!(
            records
                .iter()
                .any(|r| matches!(r.body, RecordBody::Detections(_)))
        );

        let extra: Vec<&str> = from.map(|f| vec!["--from", f]).unwrap_or_default();
        let out = replay(&file, &extra);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(0), "{controller}: {stderr}");
        assert!(stderr.contains("identical"), "{controller}: {stderr}");
        assert!(
            stderr.contains("0 messages rejected"),
            "{controller}: {stderr}"
        );
        let (equal, differ) = decision_lines(&out);
        assert_eq!(differ, 0, "{controller}");
        assert!(equal as u64 >= applied, "{controller}: {equal} < {applied}");
    }
    // y of a keyed pair cannot be replayed as received (its A came from the key): refused
    // with the way that works; the default (`auto`) takes the detections.
    let file = dir.join("fuzzylight.rec");
    let out = replay(&file, &["--from", "received"]);
    assert_eq!(out.status.code(), Some(2));
    assert_stderr_has(&out, "--from detections");
    let out = replay(&file, &[]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
}

/// Security issue (#20), item 4: `replay` reads a recording as it goes. A recording of over
/// 100 MB (a 19 × 19 grid's detections, messages and decisions for an hour) replays to
/// identical decisions with a peak resident memory under 64 MB; before, replay read the
/// whole file and decoded every record first (96 MB of records → 573 MB resident).
#[test]
fn a_large_recording_replays_in_bounded_memory() {
    let dir = temp_dir("rec-large");
    let grid = dir.join("grid");
    run_ok(
        fuzzylight()
            .args([
                "scenario", "grid", "--rows", "19", "--cols", "19", "--seed", "7", "--out",
            ])
            .arg(&grid),
    );
    let file = dir.join("grid.rec");
    let mut cmd = fuzzylight();
    cmd.args([
        "bench",
        "--controller",
        "max-pressure",
        "--noise",
        "gaussian:1",
        "--json",
    ])
    .arg("--roadnet")
    .arg(grid.join("roadnet.json"))
    .arg("--flow")
    .arg(grid.join("flow.json"))
    .arg("--record")
    .arg(&file);
    let bench: serde_json::Value = serde_json::from_slice(&run_ok(&mut cmd).stdout).unwrap();
    let size = std::fs::metadata(&file).unwrap().len();
    assert!(
        size > 100 << 20,
        "the recording is {size} bytes: too small for this test"
    );
    let out = run(fuzzylight().arg("replay").arg(&file).args([
        "--as-fast-as-possible",
        "--compare",
        "--quiet",
    ]));
    let stderr = text(&out.stderr);
    // The replay's own VmHWM (its address space after exec; the rusage a parent gets also
    // counts the test process the child was spawned from, up to hundreds of MB under
    // `cargo test`).
    let peak: u64 = stderr
        .lines()
        .find_map(|l| l.strip_prefix("peak resident memory: "))
        .and_then(|v| v.trim_end_matches(" MB").parse::<u64>().ok())
        .map(|mb| mb << 20)
        .unwrap_or_else(|| panic!("no peak memory line in: {stderr}"));
    eprintln!(
        "replay of {} MB ({} decisions): peak resident {} MB",
        size >> 20,
        bench["decisions"],
        peak >> 20
    );
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(peak < 64 << 20, "peak resident memory {} MB", peak >> 20);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Security issue (#20), item 4, for `replay --into-nodes`: a 2 × 2 grid jammed for ten hours
/// records over 100 MB (9 600 decisions with their detections, y and features); replayed into
/// real sensor, channel and controller nodes through iceoryx2, every decision and delivered
/// message equals the recorded one and the replaying process (the stand-in world) stays under
/// 64 MB peak resident memory: it reads the file as it goes, a few steps at a time.
#[test]
fn a_large_recording_replays_into_the_nodes_in_bounded_memory() {
    let dir = temp_dir("rec-large-nodes");
    let grid = dir.join("grid");
    run_ok(
        fuzzylight()
            .args(["scenario", "grid", "--rows", "2", "--cols", "2"])
            .args(["--demand", "0-36000:900", "--seed", "7", "--out"])
            .arg(&grid),
    );
    let file = dir.join("grid.rec");
    run_ok(
        fuzzylight()
            .args([
                "bench",
                "--controller",
                "max-pressure",
                "--noise",
                "gaussian:1",
            ])
            .args(["--steps", "36000", "--json", "--roadnet"])
            .arg(grid.join("roadnet.json"))
            .arg("--flow")
            .arg(grid.join("flow.json"))
            .arg("--record")
            .arg(&file),
    );
    let size = std::fs::metadata(&file).unwrap().len();
    assert!(
        size > 100_000_000,
        "the recording is {size} bytes: too small"
    );
    let out = run(fuzzylight()
        .arg("replay")
        .arg(&file)
        .args([
            "--into-nodes",
            "--as-fast-as-possible",
            "--compare",
            "--quiet",
        ])
        .arg("--log-dir")
        .arg(dir.join("logs")));
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(
        stderr.contains("identical: all 9600 decisions equal the recorded ones")
            && stderr.contains("measurements identical"),
        "{stderr}"
    );
    let peak: u64 = stderr
        .lines()
        .find_map(|l| l.strip_prefix("peak resident memory: "))
        .and_then(|v| v.trim_end_matches(" MB").parse::<u64>().ok())
        .unwrap_or_else(|| panic!("no peak memory line in: {stderr}"));
    eprintln!(
        "replay --into-nodes of {} MB: peak resident {peak} MB",
        size >> 20
    );
    assert!(peak < 64, "peak resident memory {peak} MB");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Security issue (#20), item 5 for recordings: a FIFO, a device or a directory given as the
/// recording is refused (exit 2, naming it) without reading from it — a FIFO with no writer
/// does not hang the replay.
#[test]
fn a_recording_that_is_not_a_regular_file_is_refused() {
    let dir = temp_dir("rec-fifo");
    let fifo = dir.join("fifo.rec");
    let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    for path in [fifo.as_path(), Path::new("/dev/zero"), dir.as_path()] {
        // A replay that blocked on the FIFO would never exit: it is killed at a generous
        // deadline and the test fails saying so, rather than hanging.
        let mut child = fuzzylight()
            .arg("replay")
            .arg(path)
            .arg("--as-fast-as-possible")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(120);
        while child.try_wait().unwrap().is_none() {
            if Instant::now() > deadline {
                let _ = child.kill();
                panic!(
                    "replay of {} did not exit: it blocked reading it",
                    path.display()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let out = child.wait_with_output().unwrap();
        assert_no_panic(&out);
        assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
        assert_stderr_has(&out, "not a regular file");
        assert_stderr_has(&out, &path.display().to_string());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
