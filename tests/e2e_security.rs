//! Who may move the plate (docs/security.md), through the real daemon: the TCP listener needs a
//! token for every request; a unix-socket peer of another uid is refused unless its group is
//! granted a role; roles; the e-stop rule; every refusal in the audit trail (journal, `audit_get`,
//! `shaker history --audit`, the run's recording).

mod support;

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use support::*;

const LONG: Duration = Duration::from_secs(60);

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// A raw TCP connection to the daemon's API.
struct Tcp {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl Tcp {
    fn connect(port: u16) -> Self {
        let s = TcpStream::connect(("127.0.0.1", port)).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        Tcp {
            reader: BufReader::new(s.try_clone().unwrap()),
            writer: s,
        }
    }
    fn send(&mut self, req: &Value) -> Value {
        let mut line = serde_json::to_vec(req).unwrap();
        line.push(b'\n');
        self.writer.write_all(&line).unwrap();
        let mut reply = String::new();
        self.reader.read_line(&mut reply).unwrap();
        serde_json::from_str(&reply).unwrap_or_else(|e| panic!("{e}: {reply:?}"))
    }
    /// `method` with `params`, carrying `token` if given.
    fn call(&mut self, method: &str, params: Value, token: Option<&str>) -> Value {
        let mut req = json!({ "method": method });
        if !params.is_null() {
            req["params"] = params;
        }
        if let Some(t) = token {
            req["token"] = json!(t);
        }
        self.send(&req)
    }
}

/// Every request of the API, with parameters that make sense for an idle daemon.
fn every_request() -> Vec<(&'static str, Value)> {
    vec![
        ("status", Value::Null),
        ("queue_get", Value::Null),
        ("history_get", Value::Null),
        ("audit_get", Value::Null),
        (
            "queue_item_add",
            json!({"item": {"protocol_text": hold_protocol(1, 0.2), "seed": 1}}),
        ),
        ("queue_item_remove", json!({"uid": "nope"})),
        ("queue_item_move", json!({"uid": "nope", "pos": 0})),
        ("queue_start", Value::Null),
        ("queue_stop", Value::Null),
        ("re_pause", Value::Null),
        ("re_resume", Value::Null),
        ("re_abort", json!({"reason": "test"})),
        ("inject_fault", json!({"fault": {"kind": "accel_dropout"}})),
        ("estop", Value::Null),
        // Last: it turns the connection into an event stream when accepted.
        ("subscribe", Value::Null),
    ]
}

fn refused(r: &Value) -> bool {
    r["success"] == false && r["msg"].as_str().is_some_and(|m| m.starts_with("refused"))
}

fn audit(d: &Daemon) -> Vec<Value> {
    let a = d.call("audit_get", Value::Null);
    assert_eq!(a["success"], true, "{a}");
    a["items"].as_array().unwrap().clone()
}

#[test]
fn tcp_without_a_token_is_refused_everything_with_it_allowed_and_every_refusal_audited() {
    let port = free_port();
    // A large free burst: this test counts refusals, the throttle test times them.
    let d = Daemon::start(&format!(
        "[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\n\
         [safety]\nallow_fault_injection = true\n\
         [socket]\ntcp = \"127.0.0.1:{port}\"\nrefusal_burst = 1000\n"
    ));
    let operator = d.token("operator");
    let viewer = d.token("viewer");
    assert_eq!(operator.len(), 68);
    assert_ne!(operator, viewer);
    // The tokens file is the daemon user's alone.
    {
        use std::os::unix::fs::PermissionsExt;
        let m = std::fs::metadata(d.data().join("tokens")).unwrap();
        assert_eq!(m.permissions().mode() & 0o777, 0o600);
    }
    // A wrong token: the operator's with its last character changed (same length).
    let mut wrong = operator.clone();
    let last = wrong.pop().unwrap();
    wrong.push(if last == '0' { '1' } else { '0' });

    let mut c = Tcp::connect(port);
    let mut expected_refusals = Vec::new();
    for (token, why) in [(None, "no token"), (Some(wrong.as_str()), "wrong token")] {
        for (method, params) in every_request() {
            let r = c.call(method, params, token);
            assert!(refused(&r), "{method} with {why}: {r}");
            assert!(r["msg"].as_str().unwrap().contains(why), "{r}");
            expected_refusals.push(method);
        }
    }
    // Nothing was done: the queue is empty, nothing e-stopped.
    let st = d.call("status", Value::Null);
    assert_eq!(st["items_in_queue"], 0, "{st}");
    assert_eq!(st["last_safety"], Value::Null, "{st}");

    // The viewer token watches, and is refused every operating request.
    for (method, params) in every_request() {
        if method == "estop" || method == "subscribe" {
            continue;
        }
        let r = c.call(method, params, Some(&viewer));
        let operating = !matches!(method, "status" | "queue_get" | "history_get" | "audit_get");
        if operating {
            assert!(refused(&r), "viewer {method}: {r}");
            assert!(
                r["msg"]
                    .as_str()
                    .unwrap()
                    .contains("needs the operating role"),
                "{r}"
            );
            expected_refusals.push(method);
        } else {
            assert_eq!(r["success"], true, "viewer {method}: {r}");
        }
    }

    // The operator token: every request is allowed (some find nothing to act on).
    let mut uid = None;
    for (method, params) in every_request() {
        if method == "estop" || method == "subscribe" || method == "queue_start" {
            continue;
        }
        let r = c.call(method, params, Some(&operator));
        assert!(!refused(&r), "operator {method}: {r}");
        if method == "queue_item_add" {
            assert_eq!(r["success"], true, "{r}");
            uid = r["item"]["uid"].as_str().map(str::to_owned);
        }
    }
    // A run over TCP with the token.
    let uid = uid.unwrap();
    assert_eq!(
        c.call("queue_start", Value::Null, Some(&operator))["success"],
        true
    );
    let entry = d.wait_history(&uid, LONG);
    assert_eq!(entry["outcome"], "completed", "{entry}");
    // Subscribing with the token streams events.
    let mut s = Tcp::connect(port);
    let r = s.call("subscribe", Value::Null, Some(&viewer));
    assert_eq!(r["success"], true, "{r}");

    // Every refusal is in the audit trail: who, from where, what, when.
    let a = audit(&d);
    let refusals: Vec<&Value> = a.iter().filter(|e| e["accepted"] == false).collect();
    let what: Vec<&str> = refusals
        .iter()
        .map(|e| e["what"].as_str().unwrap())
        .collect();
    assert_eq!(what, expected_refusals, "{a:#?}");
    for e in &refusals {
        assert!(e["msg"].as_str().unwrap().starts_with("refused"), "{e}");
        assert_eq!(e["via"], "tcp", "{e}");
        assert!(
            e["address"]
                .as_str()
                .is_some_and(|a| a.starts_with("127.0.0.1:")),
            "{e}"
        );
        assert!(e["when_unix_s"].as_f64().unwrap() > 1.7e9, "{e}");
        assert!(
            ["unknown", "token viewer"].contains(&e["who"].as_str().unwrap()),
            "{e}"
        );
    }
    // Accepted state changes are audited with the token's name.
    assert!(a.iter().any(|e| e["what"] == "queue_start"
        && e["accepted"] == true
        && e["who"] == "token operator"));
    // ... and journaled.
    let journaled = journal(&d)
        .iter()
        .filter(|r| r["rec"] == "audit" && r["entry"]["accepted"] == false)
        .count();
    assert_eq!(journaled, refusals.len());

    // `shaker history --audit` over TCP, the token from $SHAKER_TOKEN, then from --token-file.
    let out = shaker()
        .args(["history", "--audit", "--tcp", &format!("127.0.0.1:{port}")])
        .env("SHAKER_TOKEN", &viewer)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        text.lines().filter(|l| l.contains("REFUSED")).count(),
        refusals.len(),
        "{text}"
    );
    assert!(text.contains("token operator") && text.contains("queue_start"));
    let tf = d.dir.path().join("viewer.token");
    std::fs::write(&tf, format!("{viewer}\n")).unwrap();
    let out = shaker()
        .args(["status", "--json", "--tcp", &format!("127.0.0.1:{port}")])
        .arg("--token-file")
        .arg(&tf)
        .env_remove("SHAKER_TOKEN")
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let out = shaker()
        .args(["status", "--tcp", &format!("127.0.0.1:{port}")])
        .env_remove("SHAKER_TOKEN")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no token"));
}

#[test]
fn a_rotated_token_replaces_the_old_one_at_once() {
    let port = free_port();
    let d = Daemon::start(&format!("[socket]\ntcp = \"127.0.0.1:{port}\"\n"));
    let old = d.token("operator");
    let mut c = Tcp::connect(port);
    assert_eq!(c.call("status", Value::Null, Some(&old))["success"], true);
    let out = shaker()
        .args(["token", "rotate", "--name", "operator", "--config"])
        .arg(d.config_path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let new = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert_ne!(new, old);
    let show = shaker()
        .args(["token", "show", "--config"])
        .arg(d.config_path())
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&show.stdout).trim(), new);
    let r = c.call("status", Value::Null, Some(&old));
    assert!(
        refused(&r) && r["msg"].as_str().unwrap().contains("wrong token"),
        "{r}"
    );
    assert_eq!(c.call("status", Value::Null, Some(&new))["success"], true);
    // The viewer token was left alone.
    assert_eq!(
        c.call("status", Value::Null, Some(&d.token("viewer")))["success"],
        true
    );
}

#[test]
fn refusals_past_the_burst_are_answered_ever_later() {
    let port = free_port();
    let d = Daemon::start(&format!("[socket]\ntcp = \"127.0.0.1:{port}\"\n"));
    let mut c = Tcp::connect(port);
    let mut ms = Vec::new();
    for _ in 0..9 {
        let t0 = Instant::now();
        let r = c.call("status", Value::Null, Some("shk_guess"));
        assert!(refused(&r), "{r}");
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    eprintln!("refusal reply times, ms: {ms:.1?}");
    // The default burst of 5 at once, then 100, 200, 400, 800 ms (a new connection does not
    // start afresh: refusals are counted per address).
    assert!(ms[..5].iter().all(|&t| t < 90.0), "{ms:?}");
    let mut c2 = Tcp::connect(port);
    let t0 = Instant::now();
    assert!(refused(&c2.call("status", Value::Null, None)));
    let tenth = t0.elapsed().as_secs_f64() * 1e3;
    for (t, min) in ms[5..].iter().zip([100.0, 200.0, 400.0, 800.0]) {
        assert!(*t >= min, "{ms:?}");
    }
    assert!(tenth >= 1600.0, "10th refusal after {tenth:.0} ms");
    // A valid token is answered at once all the same.
    let t0 = Instant::now();
    assert_eq!(
        c2.call("status", Value::Null, Some(&d.token("viewer")))["success"],
        true
    );
    assert!(t0.elapsed() < Duration::from_millis(500));
    assert_eq!(
        audit(&d).iter().filter(|e| e["accepted"] == false).count(),
        10
    );
}

#[test]
fn a_web_page_cannot_reach_the_api_through_a_browser() {
    let port = free_port();
    let d = Daemon::start(&format!("[socket]\ntcp = \"127.0.0.1:{port}\"\n"));
    // What a browser sends for a page's fetch("http://127.0.0.1:PORT/", {method: "POST",
    // body: ...}): the API must not act on the body's line.
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(
        b"POST / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: text/plain\r\n\r\n\
          {\"method\":\"estop\"}\n",
    )
    .unwrap();
    let mut all = String::new();
    let _ = std::io::Read::read_to_string(&mut s, &mut all);
    let lines: Vec<&str> = all.lines().collect();
    assert_eq!(lines.len(), 1, "one refusal, then closed: {all}");
    assert!(lines[0].contains("not HTTP"), "{all}");
    let a = audit(&d);
    assert!(
        a.iter()
            .any(|e| e["what"] == "http" && e["accepted"] == false)
    );
    assert!(!a.iter().any(|e| e["what"] == "estop"), "{a:?}");
    assert_eq!(d.call("status", Value::Null)["last_safety"], Value::Null);
}

/// Runs tests/tools/api_call.py as `uid`:`gid` against the daemon's socket; its reply lines.
fn as_user(d: &Daemon, uid: u32, gid: u32, requests: &[Value]) -> Vec<Value> {
    use std::os::unix::process::CommandExt;
    // The script goes on the command line: the other uid may not be able to read the checkout.
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(include_str!("tools/api_call.py"))
        .arg(d.socket())
        .args(requests.iter().map(Value::to_string))
        .uid(uid)
        .gid(gid)
        .output()
        .expect("python3");
    assert!(out.status.success(), "{out:?}");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_unix_peer_of_another_uid_is_refused_unless_its_group_is_granted() {
    if !rustix::process::geteuid().is_root() {
        eprintln!("skipped: becoming another uid needs root (CI runs as root)");
        return;
    }
    // The socket lets anyone connect (mode 0666); the daemon decides by the peer's credentials.
    // gid 4243 is granted watching; uid 4242 is nobody the daemon knows.
    let d = Daemon::start("[socket]\nmode = \"0666\"\ngroups = { \"4243\" = \"watching\" }\n");
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(d.dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let status = json!({"method": "status"});
    let start = json!({"method": "queue_start"});
    // Another uid, its group not granted: refused at connect, whatever it sends.
    let r = as_user(&d, 4242, 4242, &[status.clone(), start.clone()]);
    assert_eq!(r.len(), 1, "{r:?}");
    assert!(refused(&r[0]), "{r:?}");
    assert!(
        r[0]["msg"]
            .as_str()
            .unwrap()
            .contains("not the daemon's uid"),
        "{r:?}"
    );
    // The same uid with the granted group: it watches, and may not operate.
    let r = as_user(&d, 4242, 4243, &[status.clone(), start.clone()]);
    assert_eq!(r[0]["success"], true, "{r:?}");
    assert!(refused(&r[1]), "{r:?}");
    assert!(
        r[1]["msg"]
            .as_str()
            .unwrap()
            .contains("needs the operating role"),
        "{r:?}"
    );
    assert_eq!(d.call("status", Value::Null)["queue_started"], false);
    // Both refusals audited, with the uid and the way in.
    let a = audit(&d);
    let refusals: Vec<(&str, &str, &str)> = a
        .iter()
        .filter(|e| e["accepted"] == false)
        .map(|e| {
            (
                e["who"].as_str().unwrap(),
                e["via"].as_str().unwrap(),
                e["what"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        refusals,
        [
            ("uid 4242", "unix", "connect"),
            ("uid 4242", "unix", "queue_start")
        ],
        "{a:#?}"
    );
}

#[test]
fn the_e_stop_rule_as_documented() {
    let port = free_port();
    let d = Daemon::start(&format!(
        "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\nlayer = \"synthetic\"\n\
         [socket]\ntcp = \"127.0.0.1:{port}\"\nestop_cooldown_s = 600\n"
    ));
    let (operator, viewer) = (d.token("operator"), d.token("viewer"));
    let mut c = Tcp::connect(port);
    let running = |d: &Daemon| {
        let t0 = Instant::now();
        loop {
            let st = d.call("status", Value::Null);
            if st["manager_state"] == "running" && st["output_on"] == true {
                return;
            }
            assert!(t0.elapsed() < LONG, "never running: {st}");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    let start_run = |c: &mut Tcp| -> String {
        let r = c.call(
            "queue_item_add",
            json!({"item": {"protocol_text": hold_protocol(1, 120.0), "seed": 1}}),
            Some(&operator),
        );
        assert_eq!(r["success"], true, "{r}");
        assert_eq!(
            c.call("queue_start", Value::Null, Some(&operator))["success"],
            true
        );
        r["item"]["uid"].as_str().unwrap().to_string()
    };

    // 1. Without a credential, no e-stop over TCP.
    let uid1 = start_run(&mut c);
    running(&d);
    assert!(refused(&c.call("estop", Value::Null, None)));
    assert_eq!(d.call("status", Value::Null)["manager_state"], "running");

    // 2. A watcher may e-stop: the drive goes to 0, the run aborts, the queue stops.
    let r = c.call("estop", Value::Null, Some(&viewer));
    assert_eq!(r["success"], true, "{r}");
    let h = d.wait_history(&uid1, LONG);
    assert_eq!(h["outcome"], "aborted", "{h}");
    // The drive stop in the run's recording names who asked.
    let m = read_mcap(std::path::Path::new(h["recording"].as_str().unwrap()));
    let sources: Vec<&str> = m.topics["/safety"]
        .iter()
        .filter(|(_, e)| e["kind"] == "estop")
        .filter_map(|(_, e)| e["estop"]["source"].as_str())
        .collect();
    assert_eq!(
        sources,
        ["token viewer via tcp"],
        "{:?}",
        m.topics["/safety"]
    );

    // 3. ... once per estop_cooldown_s: the next run is not the watcher's to stop again.
    let uid2 = start_run(&mut c);
    running(&d);
    let r = c.call("estop", Value::Null, Some(&viewer));
    assert!(refused(&r), "{r}");
    assert!(r["msg"].as_str().unwrap().contains("once per 600 s"), "{r}");
    std::thread::sleep(Duration::from_millis(300));
    let st = d.call("status", Value::Null);
    assert_eq!(st["manager_state"], "running", "{st}");
    assert_eq!(st["running_item_uid"], uid2.as_str());

    // 4. An operator may e-stop at any time.
    assert_eq!(
        c.call("estop", Value::Null, Some(&operator))["success"],
        true
    );
    let h = d.wait_history(&uid2, LONG);
    assert_eq!(h["outcome"], "aborted", "{h}");

    // 5. The daemon's own user on the unix socket, and by signal: never limited.
    assert_eq!(d.call("estop", Value::Null)["success"], true);
    assert_eq!(d.call("estop", Value::Null)["success"], true);
    let out = shaker()
        .args(["estop", "--signal", "--socket"])
        .arg(d.socket())
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");

    // Every e-stop, accepted or refused, is audited; those during a run are in its recording.
    std::thread::sleep(Duration::from_millis(300));
    let a = audit(&d);
    let estops: Vec<(&str, bool)> = a
        .iter()
        .filter(|e| e["what"] == "estop")
        .map(|e| (e["who"].as_str().unwrap(), e["accepted"].as_bool().unwrap()))
        .collect();
    let me = format!("uid {}", rustix::process::getuid().as_raw());
    assert_eq!(estops.len(), 7, "{estops:?}");
    assert_eq!(estops[0], ("unknown", false));
    assert_eq!(estops[1], ("token viewer", true));
    assert_eq!(estops[2], ("token viewer", false));
    assert_eq!(estops[3], ("token operator", true));
    assert!(estops[4].0.starts_with(&me) && estops[4].1, "{estops:?}");
    assert!(estops[5].0.starts_with(&me) && estops[5].1, "{estops:?}");
    assert_eq!(estops[6], ("signal SIGUSR1", true));
    let rec = d.wait_history(&uid2, LONG)["recording"]
        .as_str()
        .unwrap()
        .to_string();
    let m = read_mcap(std::path::Path::new(&rec));
    assert_eq!(
        m.schemas.get("/audit").map(String::as_str),
        Some("shaker.AuditEvent")
    );
    let in_run: Vec<(String, bool)> = m.topics["/audit"]
        .iter()
        .map(|(_, e)| {
            (
                format!(
                    "{} {}",
                    e["who"].as_str().unwrap(),
                    e["what"].as_str().unwrap()
                ),
                e["accepted"].as_bool().unwrap(),
            )
        })
        .collect();
    assert!(
        in_run.contains(&("token viewer estop".into(), false))
            && in_run.contains(&("token operator estop".into(), true)),
        "{in_run:?}"
    );
    assert!(
        m.topics["/audit"]
            .iter()
            .all(|(_, e)| e["run"] == uid2.as_str())
    );
}
