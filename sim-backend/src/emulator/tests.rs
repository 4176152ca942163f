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
        retries: 2,
        reconnect_ms: 1000,
        ..LinkConfig::serial(set.instrument(name).unwrap().path().display().to_string())
            .with_timeout_ms(80)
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
    // On RS-232 the emulated generator is a 33250A (the 33220A has no RS-232).
    assert_eq!(fg.identity().model, "33250A");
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

fn tcp_fgen(set: &EmulatorSet) -> FunctionGenerator {
    let addr = set.fgen_tcp_address().unwrap().to_string();
    FunctionGenerator::open(FunctionGeneratorConfig {
        link: LinkConfig::tcp(addr).with_timeout_ms(200),
        ..Default::default()
    })
    .unwrap()
}

fn expect_gain(plant: &LinearPlantConfig, f: f64) -> f64 {
    let r = f / plant.resonance_hz;
    plant.gain_g_per_v / (1.0 - r * r).hypot(r / plant.resonance_q)
}

#[test]
fn generator_over_tcp_and_lock_in_through_the_gpib_adapter() {
    let bench = quiet_bench();
    let set = EmulatorSet::start(&bench_dir(), bench.clone()).unwrap();
    let mut fg = tcp_fgen(&set);
    assert_eq!(fg.identity().model, "33220A");
    assert_eq!(
        fg.link().describe(),
        format!("tcp {}", set.fgen_tcp_address().unwrap())
    );
    let gpib = set
        .instrument("sr830_gpib")
        .unwrap()
        .path()
        .display()
        .to_string();
    let mut li = Sr830::open(Sr830Config {
        link: LinkConfig::prologix_serial(gpib, 8).with_timeout_ms(200),
        time_constant_s: 0.003,
        ..Default::default()
    })
    .unwrap();
    // Over GPIB the SR830 was told to answer on GPIB.
    assert_eq!(set.status().sr830.outx, 1);
    fg.set_frequency_hz(80.0).unwrap();
    li.expect_reference_hz(Some(80.0));
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    sleep(Duration::from_millis(150));
    let r = li.read_fundamental().unwrap();
    let expect = expect_gain(&bench.plant, 80.0);
    assert!(
        (r.amplitude_g - expect).abs() < 3.5e-3,
        "{} vs {expect}",
        r.amplitude_g
    );
    assert!((r.ref_freq_hz - 80.0).abs() < 1e-6);
    // A wrong GPIB address: the adapter's ++addr reads back, but nothing answers *IDN?.
    drop(li);
    let gpib = set
        .instrument("sr830_gpib")
        .unwrap()
        .path()
        .display()
        .to_string();
    let e = Sr830::open(Sr830Config {
        link: LinkConfig {
            retries: 0,
            ..LinkConfig::prologix_serial(gpib, 9).with_timeout_ms(100)
        },
        ..Default::default()
    })
    .err()
    .unwrap();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    fg.set_output(false).unwrap();
    assert_eq!(set.status().drive_volts, 0.0);
}

#[test]
fn the_lock_in_over_a_usbtmc_style_character_device() {
    // The usbtmc transport on a file that is not a usbtmc device reads after poll(): a pty
    // stands in for /dev/usbtmc0 here (the kernel driver's own timeout path needs the device).
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let path = set
        .instrument("sr830")
        .unwrap()
        .path()
        .display()
        .to_string();
    let mut li = Sr830::open(Sr830Config {
        link: LinkConfig::usbtmc(path).with_timeout_ms(200),
        time_constant_s: 0.003,
        ..Default::default()
    })
    .unwrap();
    assert!(li.link().describe().starts_with("usbtmc "));
    assert_eq!(li.identity().model, "SR830");
    li.event_status().unwrap();
}

#[test]
fn connecting_clears_what_the_front_panel_left() {
    let bench = quiet_bench();
    let set = EmulatorSet::start(&bench_dir(), bench.clone()).unwrap();
    {
        let mut b = set.bench();
        let g = &mut b.fgen;
        (g.am, g.fm, g.pm, g.fsk, g.burst, g.sweep) = (true, true, true, true, true, true);
        g.sync_on = false;
        g.polarity_inverted = true;
        g.offset_v = 0.5;
        g.load_ohms = 50.0;
        g.unit = "VRMS".into();
        g.function = "SQU".into();
        g.output_on = true;
        let l = &mut b.sr830;
        l.harmonic = 2;
        l.isrc = 2;
        l.icpl = 1;
        l.ilin = 3;
        l.rmod = 0;
        l.ofsl = 0;
        l.phase_deg = 30.0;
        l.oexp = [(10.0, 1), (-5.0, 2), (20.0, 1)];
    }
    let mut fg = tcp_fgen(&set);
    let mut li = Sr830::open(sr830_cfg(&set)).unwrap();
    let st = set.status();
    let g = &st.fgen;
    assert!(
        !(g.am || g.fm || g.pm || g.fsk || g.burst || g.sweep),
        "{g:?}"
    );
    assert!(g.sync_on && !g.polarity_inverted && !g.output_on);
    assert_eq!(
        (
            g.offset_v,
            g.load_ohms,
            g.unit.as_str(),
            g.function.as_str()
        ),
        (0.0, HIGH_Z, "VPP", "SIN")
    );
    let l = &st.sr830;
    assert_eq!(
        (l.harmonic, l.isrc, l.icpl, l.ilin, l.rmod, l.ofsl),
        (1, 0, 0, 0, 1, 3)
    );
    assert_eq!((l.phase_deg, l.oexp), (0.0, [(0.0, 0); 3]));
    assert!(!l.internal_ref);
    // And the reading is the plate's true fundamental.
    fg.set_frequency_hz(80.0).unwrap();
    li.expect_reference_hz(Some(80.0));
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    sleep(Duration::from_millis(150));
    let r = li.read_fundamental().unwrap();
    let expect = expect_gain(&bench.plant, 80.0);
    assert!(
        (r.amplitude_g - expect).abs() < 3.5e-3,
        "{} vs {expect}",
        r.amplitude_g
    );
}

#[test]
fn a_stale_unlock_after_a_frequency_step_is_not_a_fault_and_a_lost_reference_is() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = tcp_fgen(&set);
    let mut li = Sr830::open(sr830_cfg(&set)).unwrap();
    fg.set_frequency_hz(80.0).unwrap();
    li.expect_reference_hz(Some(80.0));
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    li.read_fundamental().unwrap();
    for f in [90.0, 250.0, 80.0] {
        // The step latches UNLK in the instrument (and RANGE across 200 Hz) before we read.
        fg.set_frequency_hz(f).unwrap();
        sleep(Duration::from_millis(60));
        assert!(
            set.status().sr830.lias & 8 != 0,
            "the emulator latched the unlock"
        );
        li.expect_reference_hz(Some(f));
        let r = li.read_fundamental().unwrap();
        assert!((r.ref_freq_hz - f).abs() < 1e-6, "{r:?}");
    }
    // The reference cable pulled: an unlock that persists is an error, not a reading.
    set.command("reference cable off").unwrap();
    let e = li.read_fundamental().unwrap_err();
    assert!(e.to_string().contains("reference unlocked"), "{e}");
    // A frequency step with no reference: the lock wait gives up within its budget.
    fg.set_frequency_hz(90.0).unwrap();
    li.expect_reference_hz(Some(90.0));
    let t = std::time::Instant::now();
    let e = li.read_fundamental().unwrap_err();
    assert!(e.to_string().contains("not locked"), "{e}");
    assert!(t.elapsed() < Duration::from_secs(3), "{:?}", t.elapsed());
    // The generator's SYNC switched off has the same effect; back on, it locks again.
    set.command("reference cable on").unwrap();
    set.bench().fgen.sync_on = false;
    assert!(li.read_fundamental().is_err());
    set.bench().fgen.sync_on = true;
    li.expect_reference_hz(Some(80.0));
    fg.set_frequency_hz(80.0).unwrap();
    li.read_fundamental().unwrap();
}

#[test]
fn auto_range_settles_at_the_right_range_and_steps_both_ways() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = tcp_fgen(&set);
    let mut li = Sr830::open(Sr830Config {
        sensitivity_v: 0.02,
        ..sr830_cfg(&set)
    })
    .unwrap();
    fg.set_frequency_hz(80.0).unwrap();
    li.expect_reference_hz(Some(80.0));
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    sleep(Duration::from_millis(100));
    // 0.81 g × 0.1 V/g / √2 = 57 mV rms against 20 mV: coarser, to 100 mV — the smallest range
    // above it — not beyond (a stale overload read before the change stepped twice, to 200 mV).
    let r = li.read_fundamental().unwrap();
    assert!(r.ranged);
    assert_eq!(r.sensitivity_v, 0.1, "{r:?}");
    assert!((r.amplitude_g - 0.814).abs() < 0.01, "{r:?}");
    for _ in 0..3 {
        assert_eq!(li.read_fundamental().unwrap().sensitivity_v, 0.1);
    }
    // The plant's gain triples (171 mV): coarser to 200 mV; back to normal: finer to 100 mV.
    set.command("plant gain 3").unwrap();
    sleep(Duration::from_millis(100));
    let r = li.read_fundamental().unwrap();
    assert_eq!(r.sensitivity_v, 0.2, "{r:?}");
    assert!((r.amplitude_g - 3.0 * 0.814).abs() < 0.03, "{r:?}");
    set.command("plant gain 0.3333333333333333").unwrap();
    sleep(Duration::from_millis(100));
    let r = li.read_fundamental().unwrap();
    assert!((r.amplitude_g - 0.814).abs() < 0.01, "{r:?}");
    assert_eq!(li.read_fundamental().unwrap().sensitivity_v, 0.1);
}

#[test]
fn a_filter_overload_is_ranged_out_and_an_input_overload_at_full_scale_stops() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = tcp_fgen(&set);
    // 5 mV full scale: the 57 mV signal is over 10 × full scale at the filter's input.
    let mut li = Sr830::open(Sr830Config {
        sensitivity_v: 0.005,
        ..sr830_cfg(&set)
    })
    .unwrap();
    fg.set_frequency_hz(80.0).unwrap();
    li.expect_reference_hz(Some(80.0));
    fg.set_amplitude_volts(1.0).unwrap();
    fg.set_output(true).unwrap();
    sleep(Duration::from_millis(60));
    assert!(
        set.status().sr830.lias & 2 != 0,
        "the emulator latched FILTR"
    );
    let r = li.read_fundamental().unwrap();
    assert!(r.ranged && r.sensitivity_v == 0.1, "{r:?}");
    assert!((r.amplitude_g - 0.814).abs() < 0.01, "{r:?}");
    // An input overload no range cures (15 × 81 mV = 1.2 V peak at the input, above its 1 V):
    // stops, naming it.
    set.command("plant gain 15").unwrap();
    sleep(Duration::from_millis(60));
    let e = li.read_fundamental().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange, "{e}");
    assert!(e.to_string().contains("input overload"), "{e}");
}

#[test]
fn below_the_20_mvpp_floor_the_output_goes_off_and_a_refused_amplitude_stops() {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let mut fg = tcp_fgen(&set);
    assert_eq!(fg.amplitude_range_vpp(), (0.02, 20.0), "33220A into high-Z");
    fg.set_frequency_hz(80.0).unwrap();
    fg.set_amplitude_volts(0.5).unwrap();
    fg.set_output(true).unwrap();
    assert!(set.status().fgen.output_on);
    // 16 mVpp: between the 10 mVpp of a 50 Ω load and the 20 mVpp high-Z floor. Off, no error.
    fg.set_amplitude_volts(0.008).unwrap();
    let st = set.status();
    assert!(!st.fgen.output_on && st.drive_volts == 0.0, "{:?}", st.fgen);
    assert_eq!(fg.output_confirmed(), Some(false));
    // At the floor (20 mVpp) it makes it.
    fg.set_amplitude_volts(0.010).unwrap();
    let st = set.status();
    assert!(
        st.fgen.output_on && (st.fgen.vpp - 0.02).abs() < 1e-12,
        "{:?}",
        st.fgen
    );
    // Someone dials 9 V of offset in on the front panel: 3 Vpp no longer fits; the instrument
    // clips and reports -222, and the driver stops rather than believe its setting.
    set.bench().fgen.offset_v = 9.0;
    let e = fg.set_amplitude_volts(1.5).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange, "{e}");
    assert!(e.to_string().contains("-222"), "{e}");
}

mod fuzz {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        // The emulators' command interpreters take whatever a driver (or line noise) sends.
        #[test]
        fn interpreters_never_panic(line in "[ -~]{0,40}", raw in proptest::collection::vec(any::<u8>(), 0..40)) {
            let mut bench = Bench::new(
                BenchConfig::default(),
                Box::new(LinearPlant::new(LinearPlantConfig::default())),
            );
            let mut models: Vec<(Box<dyn Instrument>, Interface)> = vec![
                (Box::new(sr830::Sr830Emulator::new("sr830")), Interface::Rs232),
                (Box::new(fgen::FgenEmulator::new(FgenModel::A33220, "fgen_tcp")), Interface::Lan),
                (Box::new(fgen::FgenEmulator::new(FgenModel::A33250, "fgen")), Interface::Rs232),
                (Box::new(perturber::PerturberEmulator::default()), Interface::Rs232),
            ];
            let lossy = String::from_utf8_lossy(&raw).into_owned();
            for (m, iface) in &mut models {
                for l in [line.as_str(), lossy.as_str(), "SYST:REM"] {
                    for r in m.handle(l, &mut bench, *iface) {
                        prop_assert!(!r.contains('\n') && !r.contains('\r'));
                    }
                }
            }
            // The adapter passes the instrument's terminated replies through.
            let mut adapter = prologix::PrologixAdapter::new(8);
            for l in [line.as_str(), lossy.as_str()] {
                let _ = adapter.handle(l, &mut bench, Interface::Rs232);
            }
        }
    }
}

/// scenes/small.toml (~2,000 beads), the hardware-in-the-loop bench's scene.
fn small_scene() -> crate::layer::Scene {
    crate::layer::Scene::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml"))
        .unwrap()
}

/// Polls `f` every 20 ms for up to `s` seconds.
fn within(s: f64, mut f: impl FnMut() -> bool) -> bool {
    let end = std::time::Instant::now() + Duration::from_secs_f64(s);
    while std::time::Instant::now() < end {
        if f() {
            return true;
        }
        sleep(Duration::from_millis(20));
    }
    f()
}

#[test]
fn the_layer_is_shaken_by_the_generators_drive_kicked_by_the_perturber_and_filmed_on_the_plant_clock()
 {
    let set = EmulatorSet::start(&bench_dir(), quiet_bench()).unwrap();
    let cam = crate::camera::CameraConfig {
        width_px: 128,
        height_px: 128,
        ..Default::default()
    };
    let layer = set.start_layer(&small_scene(), 1, cam).unwrap();
    assert!(within(2.0, || layer.status().time_s > 0.1));
    let s = layer.status();
    assert_eq!((s.moving, s.kicks, s.plate_changes), (0, 0, 1), "{s:?}");
    // The generator drives the plant: 80 Hz, 2.5 V peak → ~2 g on the linear plant.
    let mut fg = tcp_fgen(&set);
    fg.set_frequency_hz(80.0).unwrap();
    fg.set_amplitude_volts(2.5).unwrap();
    fg.set_output(true).unwrap();
    let half = small_scene().bead_count() / 2;
    assert!(
        within(5.0, || layer.status().moving > half),
        "{:?}",
        layer.status()
    );
    // The layer's plate is the plant's: its fundamental is what the lock-in would read.
    assert!(
        within(1.0, || {
            let g = set.status().fundamental_g;
            g > 1.0 && (layer.status().plate_g / g - 1.0).abs() < 3e-3
        }),
        "{:?} vs {} g",
        layer.status(),
        set.status().fundamental_g
    );
    // Off: the layer cools to rest.
    fg.set_output(false).unwrap();
    assert!(
        within(10.0, || layer.status().moving == 0),
        "{:?}",
        layer.status()
    );
    assert!(layer.status().plate_changes >= 3, "{:?}", layer.status());
    // A kick from the perturber reaches the layer at the time the perturber took it.
    let mut p = SerialPerturber::open(SerialPerturberConfig {
        link: link(&set, "perturber"),
        ..Default::default()
    })
    .unwrap();
    p.perturb(PerturbKick {
        x_cm: 0.0,
        y_cm: 0.0,
        speed_m_per_s: 0.5,
    })
    .unwrap();
    let kick_t = set.status().kicks[0].t_s;
    assert!(within(2.0, || layer.status().kicks == 1
        && layer.status().time_s > kick_t));
    // A frame shows the layer as it is now, stamped with the plant time it shows.
    let mut px = vec![0u8; 128 * 128];
    let before = layer.clock_s();
    let t = layer.render(&mut px, 128, 128).unwrap();
    assert!(t > before - 0.1 && t <= layer.clock_s(), "{t} vs {before}");
    assert!(px.iter().any(|&v| v > 100), "no bead highlights");
    assert!(layer.render(&mut px, 64, 64).is_none(), "wrong buffer size");
    assert_eq!(layer.status().frames, 1);
    assert!(layer.status().fault.is_none());
}
