//! End-to-end tests of `shaker daemon`: each starts the real binary on a temp dir with the
//! simulated backend, drives it over its socket (and with the `shaker` client commands), and
//! checks the recordings and the journal it leaves.
//! The suite is long because each test is one whole daemon session (start, requests, stop,
//! files), sharing the helpers of `support/`; splitting it would only split that list.

mod support;

use std::collections::BTreeSet;
use std::time::Duration;

use serde_json::{Value, json};
use support::*;

const LONG: Duration = Duration::from_secs(60);

#[test]
fn a_small_scan_completes_and_its_mcap_has_every_channel_and_the_provenance() {
    // The default layer (the simulated beads), on the tiny scene; frames small and fast.
    let d = Daemon::start(&format!(
        "[backend]\nkind = \"sim\"\n{}[recorder]\nchunk_bytes = 16384\nframe_px = 128\n",
        tiny_scene()
    ));
    let scan = d.dir.path().join("small.toml");
    std::fs::write(&scan, SMALL_SCAN).unwrap();
    // The client commands, as a user types them.
    let sock = d.socket();
    let out = shaker()
        .args(["submit", scan.to_str().unwrap(), "--seed", "3", "--socket"])
        .arg(&sock)
        .args(["--start", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reply: Value = serde_json::from_slice(&out.stdout).unwrap();
    let uid = reply["item"]["uid"].as_str().unwrap().to_string();
    let watch = shaker()
        .args(["watch", "--until-run-end", "--timeout-s", "60", "--socket"])
        .arg(&sock)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&watch.stdout);
    assert!(text.contains("completed after"), "watch output:\n{text}");
    assert!(
        text.contains("decided by") && text.contains("    0 "),
        "watch shows trial outcomes as a table:\n{text}"
    );

    let h = d.wait_history(&uid, LONG);
    assert_eq!(h["outcome"], "completed", "{h}");
    let results = &h["results"]["results"];
    assert_eq!(results[0]["freq_hz"], 80.0);
    for k in ["a_l", "a_c"] {
        let ci = results[0][k]["ci95"].as_array().unwrap();
        let est = results[0][k]["estimate"].as_f64().unwrap();
        assert!(ci[0].as_f64().unwrap() <= est && est <= ci[1].as_f64().unwrap());
        assert_eq!(results[0][k]["trials"], 3);
    }
    let n_trials = h["trials"].as_u64().unwrap() as usize;
    assert_eq!(n_trials, 6, "3 a_c + 3 a_l trials");

    let status = shaker()
        .args(["status", "--json", "--socket"])
        .arg(&sock)
        .output()
        .unwrap();
    let st: Value = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(st["manager_state"], "idle");
    assert_eq!(st["watchdog_trips"], 0);

    let m = read_mcap(std::path::Path::new(h["recording"].as_str().unwrap()));
    assert!(m.chunks > 1, "chunked: {} chunks", m.chunks);
    // Every channel is declared with its schema.
    for (topic, schema) in [
        ("/control", "shaker.ControlUpdate"),
        ("/accel", "shaker.AccelBlock"),
        ("/protocol/events", "shaker.ProtocolEvent"),
        ("/protocol/trials", "shaker.TrialOutcome"),
        ("/camera/image", "foxglove.RawImage"),
        ("/camera/phase", "shaker.PhaseMeasurement"),
        ("/scan/results", "shaker.ScanResult"),
        ("/layer/scene", "foxglove.SceneUpdate"),
        ("/safety", "shaker.SafetyEvent"),
    ] {
        assert_eq!(
            m.schemas.get(topic).map(String::as_str),
            Some(schema),
            "{topic}"
        );
    }
    // Control updates: one per 50 ms block of virtual time, in order, Γ held at the quench.
    let control = &m.topics["/control"];
    assert!(control.len() > 1000, "{} control updates", control.len());
    for w in control.windows(2) {
        assert_eq!(
            w[1].1["update"].as_u64(),
            w[0].1["update"].as_u64().map(|u| u + 1)
        );
        assert!(w[1].0 >= w[0].0, "log times monotonic");
    }
    // Γ held: in every stretch of ≥ 2 s at one set point (a trial's hold), the second half's
    // mean measured Γ (block lock-in) is within 1 % of it, far inside the ±10 % interlock band
    // (the loop's settle band is 1 %; the block lock-in's own error is of order 1/(cycles per
    // block) ≈ 0.25 % at 80 Hz).
    let mut holds = 0;
    let mut i = 0;
    while i < control.len() {
        let target = control[i].1["gamma_target_g"].as_f64().unwrap();
        let mut j = i;
        // A stretch is contiguous in time: a gap (the drive off between trials) ends it, so the
        // first update of the next start, still tagged with the old target, is not part of it.
        while j < control.len()
            && control[j].1["gamma_target_g"].as_f64() == Some(target)
            && (j == i
                || control[j].1["t_s"].as_f64().unwrap()
                    - control[j - 1].1["t_s"].as_f64().unwrap()
                    < 1.0)
        {
            j += 1;
        }
        if target > 0.5 && j - i >= 40 {
            let half = &control[(i + j) / 2..j];
            let mean = half
                .iter()
                .map(|(_, v)| v["gamma_measured_g"].as_f64().unwrap())
                .sum::<f64>()
                / half.len() as f64;
            assert!(
                (mean - target).abs() < 0.01 * target,
                "held {mean} g at {target} g over updates {i}..{j}: {:?}",
                control[i..j]
                    .iter()
                    .skip((j - i).saturating_sub(12))
                    .map(|(_, v)| (
                        v["t_s"].as_f64(),
                        v["gamma_measured_g"].as_f64(),
                        v["output_on"].as_bool(),
                        v["drive_volts"].as_f64()
                    ))
                    .collect::<Vec<_>>()
            );
            holds += 1;
        }
        i = j;
    }
    assert!(holds >= n_trials, "{holds} holds for {n_trials} trials");
    // Raw blocks: 500 samples at 10 kS/s, as many as control updates.
    let accel = &m.topics["/accel"];
    assert_eq!(accel.len(), control.len());
    assert_eq!(accel[0].1["samples_g"].as_array().unwrap().len(), 500);
    assert_eq!(accel[0].1["sample_rate_hz"], 10_000.0);
    // Trials: all of them, in order, matching the history.
    let trials = &m.topics["/protocol/trials"];
    assert_eq!(trials.len(), n_trials);
    for (i, (_, t)) in trials.iter().enumerate() {
        assert_eq!(t["trial"], i);
        assert!(t["record"]["positive"].is_boolean());
    }
    let kinds: BTreeSet<&str> = m.topics["/protocol/events"]
        .iter()
        .filter_map(|(_, e)| e["event"].as_str())
        .collect();
    for k in ["run_started", "step", "trial_started", "trial_finished"] {
        assert!(kinds.contains(k), "event {k} recorded: {kinds:?}");
    }
    let steps: BTreeSet<&str> = m.topics["/protocol/events"]
        .iter()
        .filter_map(|(_, e)| e["step"].as_str())
        .collect();
    for s in ["quench", "set_accel", "observe", "perturb", "drive_off"] {
        assert!(steps.contains(s), "step {s} recorded: {steps:?}");
    }
    // Phase measurements (the layer model's observations) and the scan result.
    assert!(!m.topics["/camera/phase"].is_empty());
    assert!(m.topics["/camera/phase"][0].1["value"]["moving_fraction"].is_number());
    let res = &m.topics["/scan/results"];
    assert!(res.iter().any(|(_, v)| v["results"][0]["freq_hz"] == 80.0));
    // The observations carry the layer's ground truth: bead counts and the true gas region.
    let phase = &m.topics["/camera/phase"];
    let beads = phase[0].1["value"]["beads"].as_u64().unwrap();
    assert!((250..350).contains(&beads), "tiny scene: {beads} beads");
    for (_, p) in phase {
        let v = &p["value"];
        let f = v["moving_beads"].as_f64().unwrap() / beads as f64;
        assert!((f - v["moving_fraction"].as_f64().unwrap()).abs() < 1e-12);
        assert!(v["true_gas"]["area_cm2"].as_f64().unwrap() >= 0.0);
    }
    assert!(
        phase
            .iter()
            .any(|(_, p)| p["value"]["moving_beads"].as_u64() > Some(0)),
        "some trial saw moving beads"
    );
    // A clean run has no safety actions.
    assert!(m.topics["/safety"].is_empty());
    // Camera frames of the simulated camera: mono8, the configured size, decodable.
    let frames = &m.topics["/camera/image"];
    assert!(frames.len() >= 10, "{} frames", frames.len());
    for (t, f) in frames {
        assert_eq!(
            (f["width"].as_u64(), f["height"].as_u64()),
            (Some(128), Some(128))
        );
        assert_eq!(f["encoding"], "mono8");
        assert_eq!(f["step"], 128);
        let data = decode_base64(f["data"].as_str().unwrap());
        assert_eq!(data.len(), 128 * 128);
        let ts = &f["timestamp"];
        let stamp_ns = ts["sec"].as_u64().unwrap() * 1_000_000_000 + ts["nsec"].as_u64().unwrap();
        assert!(stamp_ns.abs_diff(*t) < 1_000, "message time is the frame's");
    }
    // Frames at most 2 per virtual second (the default rate).
    for w in frames.windows(2) {
        assert!(
            w[1].0 - w[0].0 >= 499_000_000,
            "{} ns apart",
            w[1].0 - w[0].0
        );
    }
    // Beads show as highlights on the dark plate: some pixels far above the plate level.
    let last = decode_base64(frames[frames.len() - 1].1["data"].as_str().unwrap());
    assert!(last.iter().filter(|&&p| p > 100).count() > 100);
    // The layer in 3-D: every bead a sphere of the bead diameter, at most one update a second.
    let scenes = &m.topics["/layer/scene"];
    assert!(!scenes.is_empty());
    for (_, u) in scenes {
        let e = &u["entities"][0];
        assert_eq!(e["frame_id"], "plate");
        let spheres = e["spheres"].as_array().unwrap();
        assert_eq!(spheres.len() as u64, beads);
        let size = spheres[0]["size"]["x"].as_f64().unwrap();
        assert!((size - 1.59e-3).abs() < 1e-9, "{size}");
        for sp in spheres {
            let p = &sp["pose"]["position"];
            let r = p["x"].as_f64().unwrap().hypot(p["y"].as_f64().unwrap());
            assert!(r < 0.02, "bead on the 2 cm plate: r = {r}");
        }
    }
    for w in scenes.windows(2) {
        assert!(w[1].0 - w[0].0 >= 999_000_000);
    }
    // Provenance.
    assert_eq!(m.provenance["seed"], "3");
    assert_eq!(m.provenance["protocol"], SMALL_SCAN);
    assert!(m.provenance["config"].contains("chunk_bytes = 16384"));
    // The workspace's version, which this package and the daemon share.
    assert_eq!(m.provenance["shaker_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(m.provenance["run_uid"], uid);
    assert_eq!(m.end["outcome"], "completed");
}

#[test]
fn after_sigkill_the_mcap_reads_back_and_the_restarted_daemon_resumes_without_redoing_trials() {
    // Paced at 40× real time so the kill lands mid-run; chunks flushed every 50 ms.
    let cfg = format!(
        "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 40.0\n{}\
         [recorder]\nchunk_bytes = 8192\nflush_ms = 50\n",
        tiny_scene()
    );
    let mut d = Daemon::start(&cfg);
    let uid = d.submit(SMALL_SCAN, 5);
    let mut ev = Events::subscribe(&d);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| e["event"] == "trial_finished" && e["trial"] == 1);
    std::thread::sleep(Duration::from_millis(300));
    d.kill9();

    let first = d.data().join("runs").join(format!("{uid}-a1.mcap"));
    let bytes = std::fs::read(&first).unwrap();
    let torn = check_torn_mcap(&bytes);
    assert!(torn.chunks >= 2, "{} chunks before the tear", torn.chunks);
    assert!(
        torn.trials >= 2,
        "the two finished trials are in intact chunks"
    );
    // The recover-style reader (no end magic required) reads every message up to the tear.
    let n = mcap::sans_io::LinearReaderOptions::default().with_skip_end_magic(true);
    let reader = mcap::io::MessageReader::new_with_options(std::io::Cursor::new(&bytes), n);
    let readable = reader.take_while(|m| m.is_ok()).count();
    assert_eq!(readable, torn.messages);

    let finished_before: usize = journal(&d)
        .iter()
        .filter(|r| r["rec"] == "trial" && r["uid"] == uid.as_str())
        .count();
    assert!(finished_before >= 2);

    d.extra = format!(
        "[backend]\nkind = \"sim\"\n{}[recorder]\nchunk_bytes = 8192\n",
        tiny_scene()
    );
    d.spawn();
    let q = d.call("queue_get", Value::Null);
    let item = &q["items"][0];
    assert_eq!(item["uid"], uid.as_str());
    assert_eq!(
        item["finished_trials"].as_array().unwrap().len(),
        finished_before
    );
    assert_eq!(item["interrupted"]["attempt"], 1);
    assert_eq!(item["interrupted"]["trial"], finished_before);
    let h = d.call("history_get", Value::Null);
    assert_eq!(h["items"][0]["outcome"], "interrupted");
    // On restart nothing moves until the queue is started.
    let st = d.call("status", Value::Null);
    assert_eq!(st["manager_state"], "idle");
    assert_eq!(st["queue_started"], false);

    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    let e = d.wait_history_attempt(&uid, 2, LONG);
    assert_eq!(e["outcome"], "completed", "{e}");
    // Every trial journaled once, indices 0..n in order: none redone.
    let idx: Vec<u64> = journal(&d)
        .iter()
        .filter(|r| r["rec"] == "trial" && r["uid"] == uid.as_str())
        .map(|r| r["trial"].as_u64().unwrap())
        .collect();
    assert_eq!(idx, (0..idx.len() as u64).collect::<Vec<_>>());
    assert_eq!(idx.len(), 6);
    // The second attempt's recording starts where the first stopped.
    let m = read_mcap(std::path::Path::new(e["recording"].as_str().unwrap()));
    assert_eq!(m.provenance["resumed_trials"], finished_before.to_string());
    assert!(m.provenance["resumes_after"].contains("interrupted"));
    let t: Vec<u64> = m.topics["/protocol/trials"]
        .iter()
        .map(|(_, v)| v["trial"].as_u64().unwrap())
        .collect();
    assert_eq!(t.first().copied(), Some(finished_before as u64));
    assert_eq!(t.len(), 6 - finished_before);
    assert!(d.terminate());
}

struct Torn {
    chunks: usize,
    messages: usize,
    trials: usize,
}

/// Walks a (possibly torn) MCAP record by record: every complete record must parse, every
/// complete chunk must decompress and yield its messages; only the last record may be cut off.
fn check_torn_mcap(bytes: &[u8]) -> Torn {
    assert_eq!(&bytes[..8], mcap::MAGIC);
    let mut pos = 8;
    let mut out = Torn {
        chunks: 0,
        messages: 0,
        trials: 0,
    };
    let mut trial_channel = None;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        // A chunk being written when the process died still has its placeholder length.
        let Some(end) = (pos + 9).checked_add(len).filter(|&e| e <= bytes.len()) else {
            break; // the torn tail
        };
        let rec = mcap::parse_record(op, &bytes[pos + 9..end]).expect("complete record parses");
        match rec {
            mcap::records::Record::Channel(c) if c.topic == "/protocol/trials" => {
                trial_channel = Some(c.id)
            }
            mcap::records::Record::Chunk { header, data } => {
                out.chunks += 1;
                for r in mcap::read::ChunkReader::new(header, &data).expect("chunk opens") {
                    match r.expect("chunk record decodes") {
                        mcap::records::Record::Message { header, .. } => {
                            out.messages += 1;
                            if Some(header.channel_id) == trial_channel {
                                out.trials += 1;
                            }
                        }
                        mcap::records::Record::Channel(c) if c.topic == "/protocol/trials" => {
                            trial_channel = Some(c.id)
                        }
                        _ => {}
                    }
                }
            }
            _ => {}
        }
        pos = end;
    }
    out
}

/// Runs a hold protocol paced to real time and returns (events seen, history entry).
fn start_paced_hold(extra: &str, n: usize, hold_s: f64) -> (Daemon, String, Events) {
    let cfg = format!("[backend]\nkind = \"sim\"\nspeed = \"realtime\"\n{extra}");
    let d = Daemon::start(&cfg);
    let uid = d.submit(&hold_protocol(n, hold_s), 1);
    let ev = Events::subscribe(&d);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    (d, uid, ev)
}

#[test]
fn pause_lands_between_trials_and_resume_finishes_the_run() {
    let (d, uid, mut ev) = start_paced_hold("pace_factor = 8.0\n", 3, 1.0);
    // Ask for the pause in the middle of trial 0's hold.
    ev.until(LONG, |e| {
        e["event"] == "step" && e["step"] == "hold" && e["trial"] == 0
    });
    let r = d.call("re_pause", Value::Null);
    assert_eq!(r["success"], true, "{r}");
    assert_eq!(d.call("status", Value::Null)["manager_state"], "pausing");
    let paused = ev.until(LONG, |e| e["event"] == "paused");
    assert_eq!(
        paused["after_trials"], 1,
        "trial 0 finished before the pause"
    );
    // Trial 0 ran to its end (drive off) before the pause; no trial 1 began.
    let i_paused = ev.seen.len() - 1;
    assert!(
        ev.seen[..i_paused]
            .iter()
            .any(|e| e["event"] == "trial_finished" && e["trial"] == 0)
    );
    assert!(
        !ev.seen
            .iter()
            .any(|e| e["event"] == "trial_started" && e["trial"] == 1)
    );
    std::thread::sleep(Duration::from_millis(300));
    let st = d.call("status", Value::Null);
    assert_eq!(st["manager_state"], "paused");
    assert_eq!(st["run"]["trials_done"], 1);
    assert_eq!(st["output_on"], false);
    assert_eq!(d.call("re_resume", Value::Null)["success"], true);
    let e = d.wait_history(&uid, LONG);
    assert_eq!(e["outcome"], "completed");
    assert_eq!(e["trials"], 3);
    let i_resumed = ev.until(LONG, |e| e["event"] == "run_ended").to_string();
    assert!(!i_resumed.is_empty());
    let order: Vec<String> = ev
        .seen
        .iter()
        .filter_map(|e| match e["event"].as_str()? {
            k @ ("paused" | "resumed" | "trial_started") => Some(format!("{k}{}", e["trial"])),
            _ => None,
        })
        .collect();
    assert_eq!(
        order,
        [
            "trial_started0",
            "pausednull",
            "resumednull",
            "trial_started1",
            "trial_started2"
        ]
    );
}

/// Control updates of the stream, from index `from`.
fn control_after(ev: &Events, from: usize) -> Vec<Value> {
    ev.seen[from..]
        .iter()
        .filter(|e| e["event"] == "control")
        .cloned()
        .collect()
}

#[test]
fn abort_and_estop_take_the_drive_to_zero_within_two_control_updates() {
    for (method, params, kind) in [
        (
            "re_abort",
            json!({"reason": "camera needs adjusting"}),
            "abort",
        ),
        ("estop", Value::Null, "estop"),
    ] {
        let (d, uid, mut ev) = start_paced_hold("pace_factor = 1.0\n", 1, 5.0);
        ev.until(LONG, |e| e["event"] == "step" && e["step"] == "hold");
        // The last update the client saw before asking; the daemon may be one further on.
        let last = ev.until(LONG, |e| e["event"] == "control");
        let last_update = last["update"].as_u64().unwrap();
        assert!(last["drive_volts"].as_f64().unwrap() > 0.1);
        let mark = ev.seen.len();
        let r = d.call(method, params.clone());
        assert_eq!(r["success"], true, "{r}");
        let stop = ev.until(LONG, |e| e["event"] == "safety" && e["kind"] == kind);
        let stop_update = stop["update"].as_u64().unwrap();
        // The update that stopped the drive is published right after the safety event.
        ev.until(LONG, |e| {
            e["event"] == "control" && e["update"] == stop_update
        });
        let updates = control_after(&ev, mark);
        let zero = updates
            .iter()
            .find(|u| u["drive_volts"] == 0.0)
            .expect("a control update with the drive at 0");
        let zero_update = zero["update"].as_u64().unwrap();
        assert_eq!(zero_update, stop_update);
        // The request arrived during update last+1 at the latest; 0 V by the second update.
        assert!(
            zero_update <= last_update + 2,
            "{method}: drive 0 at update {zero_update}, request after update {last_update}"
        );
        if kind == "abort" {
            // Ramp down: halved first, then 0.
            let ramp: Vec<&Value> = updates
                .iter()
                .filter(|u| u["update"].as_u64().unwrap() < zero_update)
                .collect();
            let before = ramp.last().expect("one halved update before 0");
            let prev = updates
                .iter()
                .chain(std::iter::once(&last))
                .find(|u| u["update"].as_u64() == Some(before["update"].as_u64().unwrap() - 1))
                .unwrap_or(&last);
            // Half of the drive then commanded; the record of the update before shows the drive
            // one law step earlier, which differs by well under 1 % at a steady hold.
            let ratio =
                before["drive_volts"].as_f64().unwrap() / prev["drive_volts"].as_f64().unwrap();
            assert!((0.49..=0.51).contains(&ratio), "ramp-down ratio {ratio}");
        }
        let e = d.wait_history(&uid, LONG);
        assert_eq!(e["outcome"], "aborted");
        let reason = e["reason"].as_str().unwrap();
        if kind == "abort" {
            assert!(reason.contains("camera needs adjusting"), "{reason}");
        } else {
            assert!(reason.contains("e-stop"), "{reason}");
            assert_eq!(d.call("status", Value::Null)["queue_started"], false);
        }
        // Recorded too.
        let m = read_mcap(std::path::Path::new(e["recording"].as_str().unwrap()));
        assert!(m.topics["/safety"].iter().any(|(_, v)| v["kind"] == kind));
        let last_rec = &m.topics["/control"].last().unwrap().1;
        assert_eq!(last_rec["drive_volts"], 0.0);
        assert_eq!(last_rec["output_on"], false);
    }
}

#[test]
fn the_socket_is_private_and_other_users_are_refused() {
    use std::os::unix::fs::PermissionsExt;
    use std::os::unix::process::CommandExt;
    let mut d = Daemon::start("");
    let mode = std::fs::metadata(d.socket()).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let own = rustix::process::getuid().as_raw();
    if own != 0 {
        eprintln!("not root: cannot run a client as another user; mode check only");
        return;
    }
    // Let another user reach the socket: open the directories, then a world-writable socket,
    // so that only the daemon's peer-uid check stands between them.
    for p in [d.dir.path().to_path_buf(), d.data()] {
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let nobody = 65534;
    let as_nobody = |sock: &std::path::Path| {
        shaker()
            .args(["status", "--socket"])
            .arg(sock)
            .uid(nobody)
            .gid(nobody)
            .output()
            .unwrap()
    };
    // Mode 0600: the kernel refuses the connection.
    let out = as_nobody(&d.socket());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot reach the daemon"), "{err}");
    assert!(d.terminate());
    d.extra = "[socket]\nmode = \"0666\"\n".into();
    d.spawn();
    let mode = std::fs::metadata(d.socket()).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o666);
    let out = as_nobody(&d.socket());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("refused: peer uid {nobody}")),
        "{err}"
    );
    // The owner still gets in.
    assert_eq!(d.call("status", Value::Null)["success"], true);
    assert!(d.terminate());
}

/// Waits for the hold step, injects `fault`, and returns the run's history entry.
fn inject_during_hold(d: &Daemon, ev: &mut Events, uid: &str, fault: Value) -> Value {
    ev.until(LONG, |e| {
        e["event"] == "step" && e["step"] == "hold" && e["uid"] == uid
    });
    let r = d.call("inject_fault", json!({ "fault": fault }));
    assert_eq!(r["success"], true, "{r}");
    d.wait_history(uid, LONG)
}

#[test]
fn watchdog_and_interlocks_stop_the_drive_with_a_recorded_reason() {
    let cfg = "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 4.0\n\
               [safety]\nwatchdog_ms = 150\nallow_fault_injection = true\n";
    let mut d = Daemon::start(cfg);
    let mut ev = Events::subscribe(&d);
    for (fault, kind, reason) in [
        (
            json!({"kind": "stall_control", "ms": 600}),
            "watchdog",
            "missed its deadline",
        ),
        (
            json!({"kind": "accel_dropout"}),
            "accel_fault",
            "accelerometer fault",
        ),
        // The control loop's abort band (±10 % for 3 updates) catches it first.
        (
            json!({"kind": "drive_stuck", "factor": 1.5}),
            "loop_abort",
            "abort band",
        ),
    ] {
        let uid = d.submit(&hold_protocol(1, 3.0), 1);
        assert_eq!(d.call("queue_start", Value::Null)["success"], true);
        let e = inject_during_hold(&d, &mut ev, &uid, fault);
        assert_eq!(e["outcome"], "aborted", "{e}");
        let why = e["reason"].as_str().unwrap();
        assert!(why.contains(reason), "{kind}: {why}");
        let m = read_mcap(std::path::Path::new(e["recording"].as_str().unwrap()));
        assert!(
            m.topics["/safety"].iter().any(|(_, v)| v["kind"] == kind),
            "{kind} recorded"
        );
        let last = &m.topics["/control"].last().unwrap().1;
        assert_eq!(last["drive_volts"], 0.0, "{kind}: drive at 0");
        assert_eq!(last["output_on"], false);
        // Nothing starts unattended after a fault.
        assert_eq!(d.call("status", Value::Null)["queue_started"], false);
    }
    assert_eq!(d.call("status", Value::Null)["watchdog_trips"], 1);

    // SIGTERM mid-run: drive to 0, recording finalised, the item kept for resume.
    let uid = d.submit(&hold_protocol(2, 3.0), 1);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| {
        e["event"] == "step" && e["step"] == "hold" && e["uid"] == uid.as_str()
    });
    assert!(d.terminate(), "clean exit on SIGTERM:\n{}", d.log());
    let rec = d.data().join("runs").join(format!("{uid}-a1.mcap"));
    let m = read_mcap(&rec);
    assert_eq!(m.end["outcome"], "interrupted");
    assert_eq!(m.topics["/control"].last().unwrap().1["drive_volts"], 0.0);
    d.spawn();
    let q = d.call("queue_get", Value::Null);
    assert_eq!(q["items"][0]["uid"], uid.as_str());
    assert!(
        q["items"][0]["interrupted"]["reason"]
            .as_str()
            .unwrap()
            .contains("shutdown")
    );
    assert!(d.terminate());
}

#[test]
fn an_interlock_can_pause_the_run_which_then_redoes_only_the_cut_trial() {
    let cfg = "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 4.0\n\
               [safety]\nallow_fault_injection = true\ninterlock_action = \"pause\"\n";
    let d = Daemon::start(cfg);
    let mut ev = Events::subscribe(&d);
    let uid = d.submit(&hold_protocol(2, 2.0), 1);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| e["event"] == "trial_finished" && e["trial"] == 0);
    ev.until(LONG, |e| {
        e["event"] == "step" && e["step"] == "hold" && e["trial"] == 1
    });
    let r = d.call(
        "inject_fault",
        json!({"fault": {"kind": "drive_stuck", "factor": 1.5}}),
    );
    assert_eq!(r["success"], true);
    ev.until(LONG, |e| {
        e["event"] == "safety" && e["kind"] == "loop_abort"
    });
    let p = ev.until(LONG, |e| e["event"] == "paused");
    assert_eq!(p["after_trials"], 1);
    assert_eq!(d.call("status", Value::Null)["manager_state"], "paused");
    assert_eq!(d.call("re_resume", Value::Null)["success"], true);
    let e = d.wait_history(&uid, LONG);
    assert_eq!(e["outcome"], "completed", "{e}");
    let j = journal(&d);
    let starts: Vec<u64> = j
        .iter()
        .filter(|r| r["rec"] == "trial_start")
        .map(|r| r["trial"].as_u64().unwrap())
        .collect();
    let done: Vec<u64> = j
        .iter()
        .filter(|r| r["rec"] == "trial")
        .map(|r| r["trial"].as_u64().unwrap())
        .collect();
    assert_eq!(starts, [0, 1, 1], "trial 1 cut and redone, trial 0 not");
    assert_eq!(done, [0, 1]);
}

/// A free loopback TCP port (bound, then released for the daemon).
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// Starts `shaker daemon --config cfg` and waits for it to exit (it must, within 20 s).
fn daemon_exits(cfg: &std::path::Path) -> std::process::Output {
    let mut child = shaker()
        .arg("daemon")
        .arg("--config")
        .arg(cfg)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("the daemon kept running");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn the_loopback_tcp_listener_serves_the_api_and_other_addresses_are_refused() {
    use std::io::{BufRead, BufReader, Write};
    let port = free_port();
    let d = Daemon::start(&format!("[socket]\ntcp = \"127.0.0.1:{port}\"\n"));
    // Every request over TCP carries the daemon's token (e2e_security checks the refusals).
    let token = d.token("operator");
    let tcp = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut reader = BufReader::new(tcp.try_clone().unwrap());
    let mut writer = tcp;
    let mut call = |mut req: Value| -> Value {
        req["token"] = json!(token);
        let mut line = serde_json::to_vec(&req).unwrap();
        line.push(b'\n');
        writer.write_all(&line).unwrap();
        let mut reply = String::new();
        reader.read_line(&mut reply).unwrap();
        serde_json::from_str(&reply).unwrap()
    };
    let st = call(json!({"method": "status"}));
    assert_eq!(st["success"], true, "{st}");
    assert_eq!(st["manager_state"], "idle");
    // Submit and run over TCP; malformed input gets an error reply there too.
    let r = call(json!({"method": "queue_item_add",
        "params": {"item": {"protocol_text": hold_protocol(2, 0.5), "seed": 2}}}));
    assert_eq!(r["success"], true, "{r}");
    let uid = r["item"]["uid"].as_str().unwrap().to_string();
    let bad = call(json!({"method": "no_such_method"}));
    assert_eq!(bad["success"], false);
    assert_eq!(call(json!({"method": "queue_start"}))["success"], true);
    let t0 = std::time::Instant::now();
    let entry = loop {
        let h = call(json!({"method": "history_get"}));
        if let Some(e) = h["items"].as_array().and_then(|a| a.first()) {
            break e.clone();
        }
        assert!(t0.elapsed() < LONG, "run never finished");
        std::thread::sleep(Duration::from_millis(25));
    };
    assert_eq!(entry["uid"], uid.as_str());
    assert_eq!(entry["outcome"], "completed", "{entry}");
    // The unix socket sees the same daemon.
    assert_eq!(d.call("status", Value::Null)["history_counter"], 1);

    // Non-loopback addresses: refused at start with the file, the field and why.
    for addr in [
        "0.0.0.0:7878",
        "192.168.1.5:7878",
        "[::]:7878",
        "localhost:7878",
    ] {
        let dir = tempfile::tempdir().unwrap();
        let cfg = dir.path().join("shaker.toml");
        std::fs::write(
            &cfg,
            format!("data_dir = \"data\"\n[socket]\ntcp = \"{addr}\"\n"),
        )
        .unwrap();
        let out = daemon_exits(&cfg);
        assert!(!out.status.success(), "{addr} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("shaker.toml") && err.contains("socket.tcp") && err.contains(addr),
            "{addr}: {err}"
        );
        if addr != "localhost:7878" {
            assert!(err.contains("not a loopback address"), "{err}");
        }
        assert!(!dir.path().join("data").join("shaker.sock").exists());
    }
}

#[test]
fn a_second_daemon_on_the_same_socket_or_data_dir_is_refused_and_the_first_runs_on() {
    // The first daemon runs a paced hold while the others try to start.
    let (d, uid, mut ev) = start_paced_hold("pace_factor = 4.0\n", 2, 1.0);
    ev.until(LONG, |e| e["event"] == "run_started");
    let journal_before = journal(&d).len();

    // The same config: the data dir is locked.
    let out = daemon_exits(&d.config_path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let pid = d.child.as_ref().unwrap().id();
    assert!(
        err.contains(&format!(
            "another shaker daemon (pid {pid}) is running on the data dir"
        )),
        "{err}"
    );

    // Another data dir, the same socket: refused, the socket left alone.
    let other = tempfile::tempdir().unwrap();
    let cfg = other.path().join("shaker.toml");
    std::fs::write(
        &cfg,
        format!("data_dir = \"data\"\n[socket]\npath = {:?}\n", d.socket()),
    )
    .unwrap();
    let out = daemon_exits(&cfg);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("another shaker daemon is listening on") && err.contains("shaker.sock"),
        "{err}"
    );
    // Nothing of the refused daemons' in the first one's journal (they never replayed or
    // closed its running attempt), and its socket still answers.
    assert!(d.socket().exists());
    let st = d.call("status", Value::Null);
    assert_eq!(st["manager_state"], "running", "{st}");
    let ended_early = journal(&d)[journal_before..]
        .iter()
        .any(|r| r["rec"] == "run_end");
    assert!(
        !ended_early,
        "the running attempt was not closed by another daemon"
    );
    let h = d.wait_history(&uid, LONG);
    assert_eq!(h["outcome"], "completed", "{h}");
    assert_eq!(
        d.call("history_get", Value::Null)["items"]
            .as_array()
            .unwrap()
            .len(),
        1
    );
}

#[test]
fn on_the_bead_layer_estop_and_the_watchdog_act_through_the_rigs_own_loop() {
    // A scan on the simulated bead layer (the simulated rig's own control loop on the guarded
    // shaker), paced so the requests land while a trial holds Γ.
    for (request, kind, reason, watchdog_ms) in [
        ("estop", "estop", "e-stop", 500),
        ("stall_control", "watchdog", "missed its deadline", 150),
    ] {
        let mut d = Daemon::start(&format!(
            "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 2.0\n{}\
             [recorder]\nframe_px = 64\n[safety]\nwatchdog_ms = {watchdog_ms}\nallow_fault_injection = true\n",
            tiny_scene()
        ));
        let uid = d.submit(SMALL_SCAN, 3);
        let mut ev = Events::subscribe(&d);
        assert_eq!(d.call("queue_start", Value::Null)["success"], true);
        ev.until(LONG, |e| e["event"] == "step" && e["step"] == "observe");
        let last = ev.until(LONG, |e| {
            e["event"] == "control" && e["drive_volts"].as_f64() > Some(0.1)
        });
        let last_update = last["update"].as_u64().unwrap();
        let mark = ev.seen.len();
        let r = if request == "estop" {
            d.call("estop", Value::Null)
        } else {
            d.call(
                "inject_fault",
                json!({"fault": {"kind": "stall_control", "ms": 600}}),
            )
        };
        assert_eq!(r["success"], true, "{r}");
        let stop = ev.until(LONG, |e| e["event"] == "safety" && e["kind"] == kind);
        let stop_update = stop["update"].as_u64().unwrap();
        if request == "estop" {
            // The update that stopped the drive is published right after the safety event.
            ev.until(LONG, |e| {
                e["event"] == "control" && e["update"] == stop_update
            });
        }
        let e = d.wait_history(&uid, LONG);
        assert_eq!(e["outcome"], "aborted", "{e}");
        assert!(e["reason"].as_str().unwrap().contains(reason), "{e}");
        if request == "estop" {
            // Drive 0 at the first or second update after the request.
            assert!(
                stop_update <= last_update + 2,
                "{stop_update} vs {last_update}"
            );
            let zero = control_after(&ev, mark)
                .into_iter()
                .find(|u| u["drive_volts"] == 0.0);
            assert!(zero.is_some_and(|z| z["update"].as_u64() <= Some(last_update + 2)));
        } else {
            assert_eq!(d.call("status", Value::Null)["watchdog_trips"], 1);
        }
        let m = read_mcap(std::path::Path::new(e["recording"].as_str().unwrap()));
        assert!(m.topics["/safety"].iter().any(|(_, v)| v["kind"] == kind));
        let last_rec = &m.topics["/control"].last().unwrap().1;
        assert_eq!(last_rec["drive_volts"], 0.0);
        assert_eq!(last_rec["output_on"], false);
        assert!(!m.topics["/camera/image"].is_empty());
        assert!(d.terminate());
    }
}
