//! End-to-end test of the safety path no client can starve: with 20,000 connections opened and
//! held idle, and one half-sent request line, plain `shaker estop` finds the socket full, takes
//! the signal path by itself and says so, and the drive is at 0 within two control updates;
//! extra connections are refused with a message, the half line is cut off, and the accept loop
//! does not spin. Once the flood is gone the same command stops over the socket and says that.

mod support;

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use support::*;

const LONG: Duration = Duration::from_secs(60);

/// CPU time (user + system) the process has used, s.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the command name (which is in parentheses): utime is the 14th field overall.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    // USER_HZ is 100 on Linux.
    ticks / 100.0
}

#[test]
fn plain_estop_takes_the_signal_path_by_itself_through_20000_idle_connections_and_a_half_sent_line()
{
    // Paced to real time: one control update per 50 ms, as on the rig.
    let mut d = Daemon::start(
        "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\nlayer = \"synthetic\"\n\
         [socket]\nmax_connections = 16\nline_timeout_ms = 500\n",
    );
    let uid = d.submit(&hold_protocol(1, 60.0), 1);
    let mut ev = Events::subscribe(&d);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| {
        e["event"] == "control" && e["output_on"] == true && e["drive_volts"].as_f64() > Some(0.1)
    });

    // One connection sends half a request line and stops: cut off after line_timeout_ms.
    let mut half = UnixStream::connect(d.socket()).unwrap();
    half.write_all(br#"{"method":"sta"#).unwrap();
    let t_half = Instant::now();
    // Its reply is read as it comes, while the flood goes on: (line, time after the half line).
    half.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let cut_reader = {
        let half = half.try_clone().unwrap();
        std::thread::spawn(move || {
            let mut cut = String::new();
            let _ = BufReader::new(half).read_line(&mut cut);
            (cut, t_half.elapsed())
        })
    };

    // The flood: 20,000 connections, all held open, none sending anything (in helper processes
    // of 5,000 each: a process may hold only so many files).
    let pid = d.child.as_ref().unwrap().id();
    let tool = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/hold_connections.py");
    let t0 = Instant::now();
    let mut held = Vec::new();
    for _ in 0..4 {
        let mut c = Command::new("python3")
            .arg(&tool)
            .arg(d.socket())
            .arg("5000")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("python3");
        let mut out = BufReader::new(c.stdout.take().unwrap());
        let (mut first, mut done) = (String::new(), String::new());
        out.read_line(&mut first).unwrap();
        out.read_line(&mut done).unwrap();
        assert_eq!(done.trim(), "held 5000", "{first}");
        // The daemon keeps at most its limit; the extras are told why, at once.
        assert!(
            first.contains("at most 16 connections") && first.contains("estop --signal"),
            "{first}"
        );
        held.push(c);
    }
    let flood_s = t0.elapsed().as_secs_f64();
    // The half line was cut off with a message, after its 500 ms, whatever the flood did.
    let (cut, cut_after) = cut_reader.join().unwrap();
    assert!(cut.contains("not finished within 500 ms"), "{cut}");
    assert!(
        cut_after < Duration::from_secs(5),
        "cut off after {cut_after:?}"
    );
    drop(half);

    // Still flooded (every slot but ours held idle): no busy accept loop meanwhile.
    let c0 = cpu_s(pid);
    std::thread::sleep(Duration::from_secs(2));
    let busy = (cpu_s(pid) - c0) / 2.0;
    assert!(busy < 0.5, "daemon used {busy:.2} of a core while flooded");

    // The socket is full: a new connection is refused at once.
    let mut probe = Client::connect(&d.socket());
    probe.set_timeout(Duration::from_secs(5));
    let refusal = probe.read().expect("a refusal line");
    assert!(
        refusal["msg"]
            .as_str()
            .unwrap()
            .contains("at most 16 connections"),
        "{refusal}"
    );
    drop(probe);

    // Plain `shaker estop`, as a person presses it: the signal path, by itself.
    let t_estop = Instant::now();
    let out = shaker()
        .args(["estop", "--socket"])
        .arg(d.socket())
        .output()
        .unwrap();
    let estop_wall_s = t_estop.elapsed().as_secs_f64();
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        said.starts_with("e-stop by signal: the socket refused the e-stop (refused: the daemon serves at most 16 connections")
            && said.contains("SIGUSR1 was sent to the daemon (pid "),
        "{said}"
    );
    let stop = ev.until(LONG, |e| e["event"] == "safety" && e["kind"] == "estop");
    let at = stop["update"].as_u64().unwrap();
    ev.until(LONG, |e| e["event"] == "control" && e["update"] == at);
    let after_ms = stop["estop"]["drive_zero_after_ms"].as_f64().unwrap();
    assert_eq!(stop["estop"]["source"], "signal SIGUSR1");
    // Within two control updates (2 × 50 ms) of the request.
    assert!(after_ms <= 100.0, "drive 0 after {after_ms} ms");
    for c in ev
        .seen
        .iter()
        .filter(|e| e["event"] == "control" && e["update"].as_u64() >= Some(at))
    {
        assert_eq!(c["drive_volts"], 0.0, "{c}");
    }
    // The held connections close; the socket serves again.
    for mut c in held {
        drop(c.stdin.take());
        let _ = c.wait();
    }
    let h = d.wait_history(&uid, LONG);
    assert_eq!(h["outcome"], "aborted", "{h}");
    // With the socket free again the same command stops over it, and says so.
    let out = shaker()
        .args(["estop", "--socket"])
        .arg(d.socket())
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said}");
    assert!(said.starts_with("e-stop over the socket: "), "{said}");
    let audit = d.call("audit_get", Value::Null);
    let last = audit["items"]
        .as_array()
        .and_then(|a| a.iter().rev().find(|e| e["what"] == "estop"))
        .cloned()
        .unwrap_or(Value::Null);
    assert_ne!(last["who"], "signal SIGUSR1", "{last}");
    assert_eq!(last["accepted"], true, "{last}");
    // The e-stop is in the run's recording with its source and time to zero drive.
    let m = read_mcap(std::path::Path::new(h["recording"].as_str().unwrap()));
    let rec = m.topics["/safety"]
        .iter()
        .find(|(_, v)| v["kind"] == "estop")
        .expect("e-stop recorded");
    assert_eq!(rec.1["estop"]["source"], "signal SIGUSR1");
    assert!(rec.1["estop"]["drive_zero_after_ms"].as_f64() <= Some(100.0));
    eprintln!(
        "20,000 connections in {flood_s:.1} s; daemon CPU while flooded {busy:.3} of a core; \
         `shaker estop` {estop_wall_s:.2} s wall; drive 0 {after_ms:.1} ms after SIGUSR1"
    );
    assert!(d.terminate());
}
