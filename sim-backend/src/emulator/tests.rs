//! The real drivers against the emulators, over real pty I/O, with faults.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::sleep;
use std::time::Duration;

use shaker_drivers::serial::{
    FunctionGenerator, FunctionGeneratorConfig, LinkConfig, LockIn, SerialPerturber,
    SerialPerturberConfig, Sr830, Sr830Config,
};
use shaker_drivers::{DriveSource, Error, ErrorKind, PerturbKick, Perturber};

use super::*;

fn bench_dir() -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    std::env::temp_dir().join(format!(
        "shaker-emu-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
}

fn link(set: &EmulatorSet, name: &str) -> LinkConfig {
    LinkConfig {
        path: set.instrument(name).unwrap().path().display().to_string(),
        baud_rate: 9600,
        timeout_ms: 80,
        retries: 2,
        reconnect_ms: 1000,
    }
}

fn quiet_bench() -> BenchConfig {
    BenchConfig {
        plant: LinearPlantConfig {
            gain_drift_pct_per_min: 0.0,
            ..Default::default()
        },
        ..Default::default()
    }
}

fn sr830_cfg(set: &EmulatorSet) -> Sr830Config {
    Sr830Config {
        link: link(set, "sr830"),
        time_constant_s: 0.003,
        ..Default::default()
    }
}

#[test]
fn drivers_set_read_back_and_measure_the_plant() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = FunctionGenerator::open(FunctionGeneratorConfig {
        link: link(&set, "fgen"),
        ..Default::default()
    })
    .unwrap();
    assert_eq!(fg.identity().model, "33220A");
    let mut li = Sr830::open(sr830_cfg(&set)).unwrap();
    fg.set_frequency_hz(80.0).unwrap();
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    assert_eq!(fg.output_confirmed(), Some(true));
    let st = set.status();
    assert_eq!(st.drive_volts, 1.0);
    assert_eq!(st.drive_freq_hz, 80.0);
    // Settle: plant τ = 10 ms, lock-in 4 × 3 ms; 150 ms is > 10 τ of both.
    sleep(Duration::from_millis(150));
    let mut last = None;
    for _ in 0..4 {
        last = Some(li.read_fundamental().unwrap());
    }
    let r = last.unwrap();
    let ratio: f64 = 80.0 / 600.0;
    let expect = 0.8 / (1.0 - ratio * ratio).hypot(ratio / 8.0);
    // Noise: 0.01 g × √(ENBW/(fs/2)) with ENBW = 5/(64·3 ms) = 26 Hz → 7e-4 g; allow 5σ.
    assert!(
        (r.amplitude_g - expect).abs() < 3.5e-3,
        "{} vs {expect}",
        r.amplitude_g
    );
    assert!((r.ref_freq_hz - 80.0).abs() < 1e-6);
    fg.set_output(false).unwrap();
    assert_eq!(set.status().drive_volts, 0.0);
    // Out-of-range settings are refused before anything is sent.
    let e = fg.set_amplitude_volts(50.0).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert_eq!(set.status().fgen.vpp, 2.0);
}

#[test]
fn garbage_delays_and_dropped_bytes_are_retried() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = FunctionGenerator::open(FunctionGeneratorConfig {
        link: link(&set, "fgen"),
        ..Default::default()
    })
    .unwrap();
    let mut li = Sr830::open(sr830_cfg(&set)).unwrap();
    fg.set_frequency_hz(80.0).unwrap();
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    sleep(Duration::from_millis(100));
    let before = li.link().stats();
    set.command("sr830 garbage 1").unwrap();
    li.read_fundamental().unwrap();
    set.command("sr830 delay 200 1").unwrap();
    li.read_fundamental().unwrap();
    let after = li.link().stats();
    assert!(after.invalid_replies > before.invalid_replies);
    assert!(after.timeouts > before.timeouts);
    // A dropped byte in a SNAP? reply: the R = √(X²+Y²) check (or the parser) rejects it.
    // Some drops are harmless (a leading zero of an exponent?) — never a wrong value: compare.
    for _ in 0..10 {
        set.command("sr830 drop 1").unwrap();
        let r = li.read_fundamental().unwrap();
        assert!((r.amplitude_g - 0.814).abs() < 0.01, "{r:?}");
    }
    // The function generator: a garbled readback is re-read, the setting still lands.
    set.command("fgen garbage 2").unwrap();
    fg.set_amplitude_volts(1.5).unwrap();
    assert_eq!(set.status().fgen.vpp, 3.0);
}

#[test]
fn stuck_and_disconnected_instruments() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = FunctionGenerator::open(FunctionGeneratorConfig {
        link: link(&set, "fgen"),
        ..Default::default()
    })
    .unwrap();
    fg.set_frequency_hz(80.0).unwrap();
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    // Stuck for longer than 3 attempts × 80 ms: a Timeout, naming the command.
    set.command("fgen stuck 600").unwrap();
    let e = fg.set_amplitude_volts(1.2).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    sleep(Duration::from_millis(600));
    // Once it answers again, the off command lands.
    fg.set_output(false).unwrap();
    assert_eq!(set.status().drive_volts, 0.0);
    fg.set_output(true).unwrap();
    // Unplugged for 300 ms: the driver reopens the link and the command goes through.
    set.command("fgen disconnect 300").unwrap();
    sleep(Duration::from_millis(50));
    fg.set_output(false).unwrap();
    assert!(fg.link().stats().reconnects >= 1);
    assert_eq!(set.status().drive_volts, 0.0);
    // Unplugged for longer than the reconnect budget: Disconnected.
    set.command("fgen disconnect 2500").unwrap();
    sleep(Duration::from_millis(50));
    let e = fg.set_output(false).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
}

#[test]
fn a_lost_kick_reply_never_becomes_a_second_kick() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut p = SerialPerturber::open(SerialPerturberConfig {
        link: link(&set, "perturber"),
        ..Default::default()
    })
    .unwrap();
    let kick = PerturbKick {
        x_cm: 1.0,
        y_cm: -2.0,
        speed_m_per_s: 0.3,
    };
    p.perturb(kick).unwrap();
    set.command("perturber garbage 1").unwrap();
    p.perturb(kick).unwrap();
    set.command("perturber delay 200 1").unwrap();
    p.perturb(kick).unwrap();
    assert_eq!(set.status().kicks.len(), 3);
    set.command("perturber interlock on").unwrap();
    let e = p.perturb(kick).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Interlock);
    assert_eq!(set.status().kicks.len(), 3);
    let e = p.perturb(PerturbKick { x_cm: 9.0, ..kick }).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
}

#[test]
fn sr830_auto_ranges_on_overload() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = FunctionGenerator::open(FunctionGeneratorConfig {
        link: link(&set, "fgen"),
        ..Default::default()
    })
    .unwrap();
    let mut li = Sr830::open(Sr830Config {
        sensitivity_v: 0.02,
        ..sr830_cfg(&set)
    })
    .unwrap();
    fg.set_frequency_hz(80.0).unwrap();
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    sleep(Duration::from_millis(100));
    // 0.81 g × 0.1 V/g / √2 = 57 mV rms against a 20 mV full scale: overload, range up twice.
    let r = li.read_fundamental().unwrap();
    assert!(r.ranged);
    assert!(r.sensitivity_v >= 0.1, "{r:?}");
    assert!((r.amplitude_g - 0.814).abs() < 0.01, "{r:?}");
}
