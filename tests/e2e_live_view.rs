//! The live view, watched with Foxglove's own WebSocket client (`@foxglove/ws-protocol`, installed
//! by the npm step of `.ci/run`): what a viewer sees is what the recording holds, byte for byte,
//! and the viewer cannot command anything.

mod support;

use std::collections::HashSet;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use support::*;

const LONG: Duration = Duration::from_secs(90);

/// Where `.ci/run` installs the npm packages of the checks (`$SHAKER_NODE_MODULES` overrides).
fn node_modules() -> PathBuf {
    std::env::var_os("SHAKER_NODE_MODULES")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.ci/npm/node_modules"))
}

/// The live view's address, from the daemon's start-up line.
fn live_url(d: &Daemon) -> String {
    let t0 = Instant::now();
    loop {
        if let Some(url) = d
            .log()
            .lines()
            .find_map(|l| l.strip_prefix("live view on "))
            .and_then(|rest| rest.split_whitespace().next())
        {
            return url.to_string();
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "{}", d.log());
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn decode_b64(s: &str) -> Vec<u8> {
    decode_base64(s)
}

#[test]
fn a_foxglove_client_sees_the_run_as_it_is_recorded_and_cannot_command() {
    let nm = node_modules();
    if !external_checks_available(&nm, "@foxglove/ws-protocol")
        || !external_checks_available(&nm, "ws")
    {
        return;
    }
    let d = Daemon::start(
        "[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\n[live_view]\nlisten = \"127.0.0.1:0\"\n",
    );
    let url = live_url(&d);
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let uid = d.submit(&hold_protocol(3, 1.0), 1);

    let topics = ["/control", "/accel", "/protocol/trials"];
    let tools = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools");
    let mut viewer = Command::new("node")
        .arg(tools.join("live_view_client.js"))
        .arg(&url)
        .arg("3")
        .arg("60")
        .args(topics)
        .env("NODE_PATH", &nm)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node runs (see .ci/run)");
    // The viewer is subscribed before the run starts: wait for its advertisement line (printed
    // once it has sent its subscriptions). The run lasts well under a second here, so a viewer that
    // node starts late (a loaded machine) would otherwise see none of it.
    let mut stdout = String::new();
    let mut viewer_out = BufReader::new(viewer.stdout.take().expect("piped"));
    while !stdout.lines().any(|l| l.contains(r#""op":"advertise""#)) {
        let n = viewer_out.read_line(&mut stdout).expect("viewer stdout");
        assert!(n > 0, "the viewer ended before the advertisement: {stdout}");
    }
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    viewer_out
        .read_to_string(&mut stdout)
        .expect("viewer stdout");
    let out = viewer.wait_with_output().expect("viewer ends");
    assert!(
        out.status.success(),
        "viewer: {stdout}\n{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        d.log()
    );
    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("viewer prints JSON lines"))
        .collect();

    // Read-only: no client publishing, parameters, services or assets are offered.
    let info = lines
        .iter()
        .find(|l| l["op"] == "serverInfo")
        .expect("serverInfo");
    let caps: Vec<&str> = info["capabilities"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for c in [
        "clientPublish",
        "parameters",
        "parametersSubscribe",
        "services",
        "assets",
    ] {
        assert!(!caps.contains(&c), "{c} offered: {caps:?}");
    }
    // Every recorded topic is advertised with the recording's schema.
    let adv = lines
        .iter()
        .find(|l| l["op"] == "advertise")
        .expect("advertise");
    let advertised: Vec<(String, String, String)> = adv["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap().to_string(),
                c["schemaName"].as_str().unwrap().to_string(),
                c["encoding"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    for (topic, schema) in shaker_daemon::service::topics::TOPICS {
        assert!(
            advertised.iter().any(|(t, s, _)| t == topic && s == schema),
            "{topic} ({schema}) not advertised: {advertised:?}"
        );
    }
    let messages: Vec<&Value> = lines.iter().filter(|l| l["op"] == "message").collect();
    for t in topics {
        assert!(
            messages.iter().filter(|m| m["topic"] == t).count() >= 3,
            "{t}: {stdout}"
        );
    }

    // What the viewer saw is in the recording: same topic, same log time, same bytes.
    let h = d.wait_history(&uid, LONG);
    assert_eq!(h["outcome"], "completed", "{h}");
    let path = PathBuf::from(h["recording"].as_str().expect("recorded"));
    let bytes = std::fs::read(&path).unwrap();
    let mut recorded: HashSet<(String, u64, Vec<u8>)> = HashSet::new();
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        recorded.insert((m.channel.topic.clone(), m.log_time, m.data.to_vec()));
    }
    // The layout in examples/ names recorded topics only, and its /control plots read fields
    // that the recorded /control messages have.
    let layout: Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/foxglove-layout.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let control: Value = mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter_map(Result::ok)
        .find(|m| m.channel.topic == "/control")
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .expect("a /control message");
    let mut checked = 0;
    for (id, panel) in layout["configById"].as_object().unwrap() {
        let mut paths: Vec<&str> = panel["paths"]
            .as_array()
            .map(|ps| ps.iter().filter_map(|p| p["value"].as_str()).collect())
            .unwrap_or_default();
        paths.extend(panel["topicPath"].as_str());
        paths.extend(panel["imageMode"]["imageTopic"].as_str());
        assert!(!paths.is_empty(), "{id} shows nothing");
        for p in paths {
            let (topic, field) = p.split_once('.').unwrap_or((p, ""));
            assert!(
                shaker_daemon::service::topics::TOPICS
                    .iter()
                    .any(|(t, _)| *t == topic),
                "{id}: {topic} is not a recorded topic"
            );
            if topic == "/control" {
                assert!(
                    control.get(field).is_some(),
                    "{id}: /control has no {field}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 3, "Γ measured, Γ target and drive volts");
    for m in &messages {
        let key = (
            m["topic"].as_str().unwrap().to_string(),
            m["logTimeNs"].as_str().unwrap().parse::<u64>().unwrap(),
            decode_b64(m["data"].as_str().unwrap()),
        );
        assert!(
            recorded.contains(&key),
            "{} at {} ns: not in the recording",
            key.0,
            key.1
        );
    }
}

#[test]
fn a_live_view_beyond_loopback_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("shaker.toml");
    std::fs::write(
        &cfg,
        "data_dir = \"data\"\n[live_view]\nlisten = \"0.0.0.0:8765\"\n",
    )
    .unwrap();
    let out = shaker()
        .arg("daemon")
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("live_view.listen") && err.contains("loopback"),
        "{err}"
    );
}
