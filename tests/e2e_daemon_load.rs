//! The daemon under hostile and heavy use: 1,000 fuzzed malformed API messages and 100
//! concurrent clients while a run goes on, and the control-update timing under that load.

mod support;

use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng, rngs::StdRng};
use serde_json::Value;
use support::*;

const LONG: Duration = Duration::from_secs(90);

/// One malformed request line (without its newline), drawn from `r`.
fn malformed(r: &mut StdRng) -> Vec<u8> {
    const TEMPLATES: [&str; 6] = [
        r#"{"method":"status"}"#,
        r#"{"method":"queue_get","id":17}"#,
        r#"{"method":"history_get"}"#,
        r#"{"method":"queue_item_remove","params":{"uid":"none"}}"#,
        r#"{"method":"queue_item_move","params":{"uid":"x","pos":3}}"#,
        r#"{"method":"queue_item_add","params":{"item":{"protocol_text":"[hold]"}}}"#,
    ];
    match r.random_range(0..9) {
        // Random bytes (often not UTF-8), no newline inside.
        0 => (0..r.random_range(1..200))
            .map(|_| r.random_range(0..=255u8))
            .map(|b| if b == b'\n' { b' ' } else { b })
            .collect(),
        // A valid request, truncated.
        1 => {
            let t = TEMPLATES[r.random_range(0..TEMPLATES.len())].as_bytes();
            t[..r.random_range(1..t.len())].to_vec()
        }
        // A valid request with bytes flipped: the result must not parse as valid JSON of a
        // known method with valid parameters, so flips go to structural characters.
        2 => {
            let mut t = TEMPLATES[r.random_range(0..3)].as_bytes().to_vec();
            for _ in 0..r.random_range(1..4) {
                let i = r.random_range(0..t.len());
                t[i] = b"{}[]:,\"\\"[r.random_range(0..8)];
            }
            if serde_json::from_slice::<Value>(&t).is_ok() {
                t.insert(0, b'#');
            }
            t
        }
        // Unknown methods.
        3 => format!(r#"{{"method":"m{}"}}"#, r.random_range(0..1_000_000u32)).into_bytes(),
        // Known methods, wrong parameter types.
        4 => match r.random_range(0..4) {
            0 => br#"{"method":"queue_item_move","params":{"uid":7,"pos":"top"}}"#.to_vec(),
            1 => br#"{"method":"queue_item_add","params":{"item":42}}"#.to_vec(),
            2 => br#"{"method":"status","params":{"verbose":true}}"#.to_vec(),
            _ => br#"{"method":"inject_fault","params":{"fault":{"kind":"meteor"}}}"#.to_vec(),
        },
        // Not an object.
        5 => ["null", "42", "\"status\"", "[]", "true", "1e999"][r.random_range(0..6)]
            .as_bytes()
            .to_vec(),
        // Deep nesting (beyond serde_json's recursion limit).
        6 => {
            let n = r.random_range(200..2000);
            let mut v = b"{\"method\":".to_vec();
            v.extend(std::iter::repeat_n(b'[', n));
            v.extend(std::iter::repeat_n(b']', n));
            v.push(b'}');
            v
        }
        // A long line (within the 1 MiB limit) of junk.
        7 => vec![b'x'; r.random_range(10_000..200_000)],
        // A protocol that does not parse (a refused submission).
        _ => br#"{"method":"queue_item_add","params":{"item":{"protocol_text":"[hold]\nfreq_hz = -1\n"}}}"#.to_vec(),
    }
}

#[test]
fn fuzzed_messages_and_100_concurrent_clients_leave_the_daemon_running_and_the_run_unaffected() {
    // Paced (4× real time) so the load overlaps the run; the recorder kept busy with small
    // chunks flushed often.
    let cfg = "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 4.0\n\
               [recorder]\nchunk_bytes = 16384\nflush_ms = 20\n";
    let mut d = Daemon::start(cfg);
    let protocol = hold_protocol(3, 2.0);

    // Reference: the same protocol and seed with nobody else talking to the daemon.
    let a = d.submit(&protocol, 7);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    let ref_entry = d.wait_history(&a, LONG);
    assert_eq!(ref_entry["outcome"], "completed");

    // Subscribe first: the queue is still started, so the run begins as soon as it is queued.
    let mut ev = Events::subscribe(&d);
    let b = d.submit(&protocol, 7);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| {
        e["event"] == "run_started" && e["uid"] == b.as_str()
    });
    let sock = d.socket();

    // 1,000 malformed messages over 4 connections, seeded; each must get one error reply and
    // leave its connection usable.
    let fuzzers: Vec<_> = (0..4u64)
        .map(|k| {
            let sock = sock.clone();
            std::thread::spawn(move || {
                let mut r = StdRng::seed_from_u64(1000 + k);
                let mut c = Client::connect(&sock);
                let mut errors = 0;
                for _ in 0..250 {
                    let mut line = malformed(&mut r);
                    line.push(b'\n');
                    c.send_raw(&line);
                    let reply = c.read().expect("one reply per malformed line");
                    assert_eq!(reply["success"], false, "accepted: {reply}");
                    assert!(reply["msg"].as_str().is_some_and(|m| !m.is_empty()));
                    errors += 1;
                }
                assert_eq!(c.call("status", Value::Null)["success"], true);
                errors
            })
        })
        .collect();
    // 100 concurrent clients: each asks for the status and the queue; every fifth follows the
    // event stream for a while.
    let clients: Vec<_> = (0..100)
        .map(|k| {
            let sock = sock.clone();
            std::thread::spawn(move || {
                let mut c = Client::connect(&sock);
                assert_eq!(c.call("status", Value::Null)["success"], true);
                assert_eq!(c.call("queue_get", Value::Null)["success"], true);
                if k % 5 == 0 {
                    let mut s = Client::connect(&sock);
                    assert_eq!(s.call("subscribe", Value::Null)["success"], true);
                    for _ in 0..50 {
                        assert!(s.read().is_some(), "event stream");
                    }
                }
                assert_eq!(c.call("history_get", Value::Null)["success"], true);
            })
        })
        .collect();
    let errors: usize = fuzzers.into_iter().map(|t| t.join().unwrap()).sum();
    assert_eq!(errors, 1000);
    for t in clients {
        t.join().unwrap();
    }
    // A connection that sends half a line and hangs up does no harm either.
    let mut c = Client::connect(&sock);
    c.send_raw(b"{\"method\":\"sta");
    drop(c);

    assert!(d.alive(), "the daemon survived:\n{}", d.log());
    // The load overlapped the run.
    assert_eq!(
        d.call("status", Value::Null)["running_item_uid"],
        b.as_str(),
        "run still going after the load"
    );
    let b_entry = d.wait_history(&b, LONG);
    assert_eq!(b_entry["outcome"], "completed");
    // The run is unaffected: the simulator runs in virtual time from the same seed, so every
    // trial's measured Γ is bit-for-bit the reference run's.
    let trials = |e: &Value| -> Vec<Value> {
        let m = read_mcap(std::path::Path::new(e["recording"].as_str().unwrap()));
        m.topics["/protocol/trials"]
            .iter()
            .map(|(_, v)| v.clone())
            .collect()
    };
    assert_eq!(trials(&b_entry), trials(&ref_entry));
    assert_eq!(trials(&b_entry).len(), 3);
    let st = d.call("status", Value::Null);
    assert_eq!(st["watchdog_trips"], 0, "no missed deadline");

    // Control-update timing under the load, from the recording.
    let m = read_mcap(std::path::Path::new(b_entry["recording"].as_str().unwrap()));
    let mut late: Vec<f64> = m.topics["/control"]
        .iter()
        .map(|(_, v)| v["late_us"].as_f64().unwrap())
        .collect();
    late.sort_by(f64::total_cmp);
    let max_late_ms = late.last().copied().unwrap_or(0.0) / 1000.0;
    // The watchdog's deadline (500 ms): no update came anywhere near it.
    assert!(max_late_ms < 500.0, "max lateness {max_late_ms} ms");
    eprintln!(
        "control updates {}: lateness p50 {:.3} ms, max {:.3} ms",
        late.len(),
        late[late.len() / 2] / 1000.0,
        max_late_ms
    );
    assert!(d.terminate());
}

/// Figures for docs/benchmarks.md: a 20 s run paced to real time (one update per 50 ms) while 8
/// threads hammer the API and the recorder writes every raw block into 16 KiB chunks.
/// `cargo test -p shaker-e2e --test e2e_daemon_load -- --ignored --nocapture`
#[test]
#[ignore]
fn control_update_latency_under_load_figures() {
    let cfg = "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 1.0\n\
               [recorder]\nchunk_bytes = 16384\nflush_ms = 20\n";
    let mut d = Daemon::start(cfg);
    let uid = d.submit(&hold_protocol(4, 4.0), 1);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sock = d.socket();
    let hammers: Vec<_> = (0..8u64)
        .map(|k| {
            let (sock, stop) = (sock.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut r = StdRng::seed_from_u64(k);
                let mut c = Client::connect(&sock);
                let mut n = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    if k % 2 == 0 {
                        c.call("status", Value::Null);
                    } else {
                        let mut l = malformed(&mut r);
                        l.push(b'\n');
                        c.send_raw(&l);
                        c.read();
                    }
                    n += 1;
                }
                n
            })
        })
        .collect();
    let t0 = Instant::now();
    let e = d.wait_history(&uid, Duration::from_secs(120));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let requests: u64 = hammers.into_iter().map(|t| t.join().unwrap()).sum();
    let wall = t0.elapsed().as_secs_f64();
    assert_eq!(e["outcome"], "completed");
    let m = read_mcap(std::path::Path::new(e["recording"].as_str().unwrap()));
    let pick = |k: &str| {
        let mut v: Vec<f64> = m.topics["/control"]
            .iter()
            .map(|(_, u)| u[k].as_f64().unwrap())
            .collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p) as usize];
    let (lat, late) = (pick("latency_us"), pick("late_us"));
    let missed = late.iter().filter(|&&l| l > 50_000.0).count();
    println!(
        "updates {} in {wall:.1} s wall, {requests} API requests ({:.0}/s)",
        lat.len(),
        requests as f64 / wall
    );
    println!(
        "loop work per update: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        q(&lat, 0.5),
        q(&lat, 0.99),
        lat[lat.len() - 1]
    );
    println!(
        "lateness vs schedule: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; updates later than one \
         period (50 ms): {missed}",
        q(&late, 0.5),
        q(&late, 0.99),
        late[late.len() - 1]
    );
    println!(
        "watchdog trips: {}",
        d.call("status", Value::Null)["watchdog_trips"]
    );
    assert!(d.terminate());
}
