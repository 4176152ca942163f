//! Table-driven conformance of the emulators' command interpreters to the manuals' command
//! tables: every setting in each of its spellings (short and long forms, any case, with and
//! without the optional nodes and the space), read back with its query; values out of range give
//! the documented error (the SR830: EXE, bit 4 of `*ESR?`; the 33220A: -222 and the value
//! clipped to the limit); wrong syntax gives its error (CMD, bit 5; -102/-108/-109/-113/-131/
//! -138/-224).

use super::fgen::FgenEmulator;
use super::sr830::Sr830Emulator;
use super::*;

fn bench() -> Bench {
    Bench::new(
        BenchConfig::default(),
        Box::new(LinearPlant::new(LinearPlantConfig::default())),
    )
}

fn ask(m: &mut dyn Instrument, b: &mut Bench, line: &str, iface: Interface) -> String {
    let r = m.handle(line, b, iface);
    assert_eq!(r.len(), 1, "`{line}` → {r:?}");
    r[0].clone()
}

fn tell(m: &mut dyn Instrument, b: &mut Bench, line: &str, iface: Interface) {
    let r = m.handle(line, b, iface);
    assert!(r.is_empty(), "`{line}` should not answer: {r:?}");
}

// ---------------------------------------------------------------- SR830

/// (set commands in several spellings, query spellings, expected reply, an out-of-range set).
/// From the SR830 manual's command list (ch. 5), ranges as documented there.
const SR830_TABLE: &[(&[&str], &[&str], &str, &str)] = &[
    (
        &["PHAS 45.5", "PHAS45.5", "phas 45.50", "PHAS 405.5"],
        &["PHAS?", "phas?", "PHAS ?"],
        "45.50",
        "PHAS 730",
    ),
    (&["FMOD 0", "FMOD0", "fmod 0.0"], &["FMOD?"], "0", "FMOD 2"),
    (&["RSLP 1", "RSLP1", "rslp 1"], &["RSLP?"], "1", "RSLP 3"),
    (&["HARM 2", "HARM2", "harm 2.0"], &["HARM?"], "2", "HARM 0"),
    (
        &["SLVL 0.5", "SLVL0.5", "slvl .5E0", "SLVL 0.5009"],
        &["SLVL?"],
        "0.500",
        "SLVL 5.1",
    ),
    (&["ISRC 1", "ISRC1", "isrc 1"], &["ISRC?"], "1", "ISRC 4"),
    (&["IGND 1", "IGND1"], &["IGND?"], "1", "IGND 2"),
    (&["ICPL 1", "ICPL1"], &["ICPL?"], "1", "ICPL 2"),
    (&["ILIN 3", "ILIN3"], &["ILIN?"], "3", "ILIN 4"),
    (
        &["SENS 23", "SENS23", "sens 23", "SENS 2.3E1"],
        &["SENS?", "sens?"],
        "23",
        "SENS 27",
    ),
    (&["RMOD 2", "RMOD2"], &["RMOD?"], "2", "RMOD 3"),
    (&["OFLT 7", "OFLT7", "oflt 7"], &["OFLT?"], "7", "OFLT 20"),
    (&["OFSL 3", "OFSL3"], &["OFSL?"], "3", "OFSL 4"),
    (&["SYNC 1", "SYNC1"], &["SYNC?"], "1", "SYNC 2"),
    (&["OUTX 0", "OUTX0"], &["OUTX?"], "0", "OUTX 2"),
    (&["OVRM 1", "OVRM1"], &["OVRM?"], "1", "OVRM 2"),
    (&["LOCL 2", "LOCL2"], &["LOCL?"], "2", "LOCL 3"),
    (&["KCLK 0", "KCLK0"], &["KCLK?"], "0", "KCLK 2"),
    (&["ALRM 0", "ALRM0"], &["ALRM?"], "0", "ALRM 2"),
    (
        &["SRAT 13", "SRAT13", "SRAT13.000000"],
        &["SRAT?"],
        "13",
        "SRAT 15",
    ),
    (&["SEND 0", "SEND0"], &["SEND?"], "0", "SEND 2"),
    (&["TSTR 1", "TSTR1"], &["TSTR?"], "1", "TSTR 2"),
    (&["*PSC 0", "*PSC0", "*psc 0"], &["*PSC?"], "0", "*PSC 2"),
    (&["*ESE 5", "*ESE5"], &["*ESE?"], "5", "*ESE 256"),
    (&["*SRE 8", "*SRE8"], &["*SRE?"], "8", "*SRE 256"),
    (&["ERRE 3", "ERRE3"], &["ERRE?"], "3", "ERRE 256"),
    (&["LIAE 9", "LIAE9"], &["LIAE?"], "9", "LIAE 256"),
    (
        &["DDEF 1,1,0", "DDEF1,1,0", "ddef 1, 1, 0"],
        &["DDEF? 1", "DDEF?1", "DDEF?1;"],
        "1,0",
        "DDEF 1,5,0",
    ),
    (
        &["FPOP 2,1", "FPOP2,1"],
        &["FPOP? 2", "FPOP?2"],
        "1",
        "FPOP 2,2",
    ),
    (
        &["OEXP 2,10.5,1", "OEXP2,10.5,1", "oexp 2, 10.50, 1"],
        &["OEXP? 2", "OEXP?2"],
        "10.50,1",
        "OEXP 2,106,0",
    ),
    (
        &["AUXV 3,1.25", "AUXV3,1.25", "AUXV3,1.250000;"],
        &["AUXV? 3", "AUXV?3", "AUXV?3;"],
        "1.250",
        "AUXV 3,11",
    ),
    (
        &["FREQ 1234.5678", "FREQ1234.5678", "freq 1.2345678e3"],
        &["FREQ?"],
        "1234.6",
        "FREQ 102001",
    ),
];

fn event_status(m: &mut dyn Instrument, b: &mut Bench) -> u8 {
    ask(m, b, "*ESR?", Interface::Rs232).parse().unwrap()
}

#[test]
fn sr830_settings_round_trip_in_every_spelling_and_refuse_out_of_range_with_exe() {
    let mut m = Sr830Emulator::new("sr830");
    for (sets, queries, want, bad) in SR830_TABLE {
        let mut b = bench();
        event_status(&mut m, &mut b); // clear PON
        for set in *sets {
            // Reset the value first so each spelling has to change it.
            tell(&mut m, &mut b, "*RST", Interface::Rs232);
            tell(&mut m, &mut b, set, Interface::Rs232);
            for q in *queries {
                let got = ask(&mut m, &mut b, q, Interface::Rs232);
                assert_eq!(&got, want, "`{set}` then `{q}`");
            }
            assert_eq!(event_status(&mut m, &mut b), 0, "`{set}` raised an error");
        }
        let before = ask(&mut m, &mut b, queries[0], Interface::Rs232);
        tell(&mut m, &mut b, bad, Interface::Rs232);
        assert_eq!(
            event_status(&mut m, &mut b),
            sr830_esr::EXE,
            "`{bad}`: EXE (bit 4) only"
        );
        assert_eq!(
            ask(&mut m, &mut b, queries[0], Interface::Rs232),
            before,
            "`{bad}` must not change the setting"
        );
    }
}

mod sr830_esr {
    pub const EXE: u8 = 1 << 4;
    pub const CMD: u8 = 1 << 5;
}

#[test]
fn sr830_syntax_errors_status_registers_and_outputs() {
    let mut m = Sr830Emulator::new("sr830");
    let mut b = bench();
    let rs = Interface::Rs232;
    // Power-on: PON (bit 7) until read.
    assert_eq!(event_status(&mut m, &mut b), 0x80);
    for bad in [
        "FOO?",
        "SENSX",
        "SENS",
        "OUTP? 5,1",
        "SNAP? 1",
        "SNAP? 1,2,3,4,5,6,7",
    ] {
        m.handle(bad, &mut b, rs);
        let e = event_status(&mut m, &mut b);
        assert!(e & (sr830_esr::CMD | sr830_esr::EXE) != 0, "`{bad}`: {e}");
    }
    m.handle("FOO", &mut b, rs);
    assert_eq!(event_status(&mut m, &mut b), sr830_esr::CMD);
    // *ESR? i reads (and clears) one bit; *STB? bit 5 follows an enabled event bit.
    tell(&mut m, &mut b, "*ESE 32", rs);
    m.handle("BAD?", &mut b, rs);
    assert_eq!(ask(&mut m, &mut b, "*STB? 5", rs), "1");
    assert_eq!(ask(&mut m, &mut b, "*ESR? 5", rs), "1");
    assert_eq!(ask(&mut m, &mut b, "*ESR? 5", rs), "0");
    // *STB?: no scan (bit 0) and no command in progress (bit 1) at rest.
    assert_eq!(ask(&mut m, &mut b, "*STB?", rs), "3");
    assert_eq!(ask(&mut m, &mut b, "ERRS?", rs), "0");
    // Several commands on one line, each query answered.
    let r = m.handle("SENS 20;SENS?;OFLT?", &mut b, rs);
    assert_eq!(r, vec!["20".to_string(), "8".to_string()]);
    // SNAP? takes 2 to 6 of the 11 items; OUTP? 1..4.
    let r = ask(&mut m, &mut b, "SNAP?1,2,3,4,5,6", rs);
    assert_eq!(r.split(',').count(), 6);
    let r = ask(&mut m, &mut b, "SNAP? 9,10,11", rs);
    let f: f64 = r.split(',').next().unwrap().parse().unwrap();
    assert_eq!(f, 1000.0);
    for q in [
        "OUTP?1", "OUTP? 2", "outp?3", "OUTP ? 4", "OUTR?1", "OAUX?1",
    ] {
        ask(&mut m, &mut b, q, rs).parse::<f64>().unwrap();
    }
    // FREQ is refused with an external reference (EXE).
    tell(&mut m, &mut b, "FMOD 0", rs);
    tell(&mut m, &mut b, "FREQ 100", rs);
    assert_eq!(event_status(&mut m, &mut b), sr830_esr::EXE);
    // Replies go to the interface OUTX selects: after OUTX 1, nothing on RS-232.
    tell(&mut m, &mut b, "OUTX 1", rs);
    assert!(m.handle("*IDN?", &mut b, rs).is_empty());
    assert_eq!(m.handle("*IDN?", &mut b, Interface::Gpib).len(), 1);
    // *RST brings the sine out up to 1.000 V rms (why the driver never sends it).
    tell(&mut m, &mut b, "*RST", Interface::Gpib);
    assert_eq!(ask(&mut m, &mut b, "SLVL?", rs), "1.000");
    // Data storage: points accumulate at the sample rate while a scan runs.
    tell(&mut m, &mut b, "SRAT 13;REST;STRT", rs);
    std::thread::sleep(Duration::from_millis(60));
    let n: u32 = ask(&mut m, &mut b, "SPTS?", rs).parse().unwrap();
    assert!((20..=80).contains(&n), "512 Hz × ~60 ms: {n}");
    let r = ask(&mut m, &mut b, "TRCA? 1,0,3", rs);
    assert_eq!(r.matches(',').count(), 3);
}

#[test]
fn sr830_a_frequency_step_latches_unlock_until_read() {
    let mut m = Sr830Emulator::new("sr830");
    let mut b = bench();
    let rs = Interface::Rs232;
    tell(&mut m, &mut b, "FMOD 0", rs);
    b.fgen.freq_hz = 80.0;
    std::thread::sleep(Duration::from_millis(60));
    m.handle("LIAS?", &mut b, rs);
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(ask(&mut m, &mut b, "LIAS? 3", rs), "0", "locked at 80 Hz");
    // A generator step: unlocked for the acquisition time (40 ms here), and latched after.
    b.sync();
    b.fgen.freq_hz = 90.0;
    b.sync();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(
        ask(&mut m, &mut b, "LIAS? 3", rs),
        "1",
        "stale unlock is latched"
    );
    assert_eq!(
        ask(&mut m, &mut b, "LIAS? 3", rs),
        "0",
        "read once, cleared"
    );
    // No reference at all (generator SYNC off): unlocked on every read.
    b.fgen.sync_on = false;
    for _ in 0..2 {
        assert_eq!(ask(&mut m, &mut b, "LIAS? 3", rs), "1");
    }
    // LIAE enables bit 3 into *STB? bit 3.
    tell(&mut m, &mut b, "LIAE 8", rs);
    let stb: u8 = ask(&mut m, &mut b, "*STB?", rs).parse().unwrap();
    assert!(stb & 8 != 0, "{stb}");
}

// ---------------------------------------------------------------- 33220A

/// (set commands in several spellings, query spellings, expected reply). From the 33220A
/// user's guide, ch. 4 (SCPI command reference).
fn fgen_table() -> Vec<(Vec<&'static str>, Vec<&'static str>, String)> {
    use scpi::nr3;
    vec![
        (
            vec![
                "FREQ 1234.5",
                "FREQuency 1234.5",
                "SOUR:FREQ 1234.5",
                "source:frequency 1.2345 KHZ",
                "freq 1.2345E+03",
                ":FREQ 1234.5HZ",
            ],
            vec!["FREQ?", "FREQUENCY?", "SOURce:FREQuency?", "freq?"],
            nr3(1234.5),
        ),
        (
            vec![
                "VOLT 1.5",
                "VOLTage 1.5",
                "SOUR:VOLT:LEV:IMM:AMPL 1.5",
                "volt 1500 MV",
                "VOLT 1.5 VPP",
                "VOLT 1500MVPP",
            ],
            vec![
                "VOLT?",
                "VOLTAGE?",
                "SOURCE:VOLTAGE:LEVEL:IMMEDIATE:AMPLITUDE?",
            ],
            nr3(1.5),
        ),
        (
            vec![
                "VOLT:OFFS 0.25",
                "VOLTage:OFFSet 250 MV",
                "SOUR:VOLT:OFFS 0.25",
            ],
            vec!["VOLT:OFFS?", "VOLTAGE:OFFSET?"],
            nr3(0.25),
        ),
        (
            vec!["VOLT:UNIT VRMS", "VOLTage:UNIT vrms"],
            vec!["VOLT:UNIT?", "voltage:unit?"],
            "VRMS".into(),
        ),
        (
            vec!["FUNC SQU", "FUNCtion SQUare", "SOUR:FUNC:SHAP squ"],
            vec!["FUNC?", "FUNCTION?"],
            "SQU".into(),
        ),
        (
            vec!["OUTP ON", "OUTPut 1", "OUTP:STAT ON", "output:state on"],
            vec!["OUTP?", "OUTPUT?", "OUTP:STAT?"],
            "1".into(),
        ),
        (
            vec!["OUTP:LOAD 600", "OUTPut:LOAD 600", "OUTP:LOAD 0.6 KOHM"],
            vec!["OUTP:LOAD?", "OUTPUT:LOAD?"],
            nr3(600.0),
        ),
        (
            vec!["OUTP:LOAD INF", "OUTPut:LOAD INFinity", "outp:load inf"],
            vec!["OUTP:LOAD?"],
            nr3(9.9e37),
        ),
        (
            vec!["OUTP:SYNC OFF", "OUTPut:SYNC 0"],
            vec!["OUTP:SYNC?", "OUTPUT:SYNC?"],
            "0".into(),
        ),
        (
            vec!["OUTP:POL INV", "OUTPut:POLarity INVerted"],
            vec!["OUTP:POL?"],
            "INV".into(),
        ),
        (
            vec!["AM:STAT ON", "SOUR:AM:STATe 1", "am:state on"],
            vec!["AM:STAT?", "SOURCE:AM:STATE?"],
            "1".into(),
        ),
        (
            vec!["FM:STAT ON", "FM:STATe 1"],
            vec!["FM:STAT?"],
            "1".into(),
        ),
        (
            vec!["PM:STAT ON", "PM:STATe 1"],
            vec!["PM:STAT?"],
            "1".into(),
        ),
        (
            vec!["FSK:STAT ON", "FSKey:STATe 1"],
            vec!["FSK:STAT?", "FSKEY:STATE?"],
            "1".into(),
        ),
        (
            vec!["BURS:STAT ON", "BURSt:STATe 1"],
            vec!["BURS:STAT?", "BURST:STATE?"],
            "1".into(),
        ),
        (
            vec!["SWE:STAT ON", "SWEep:STATe 1"],
            vec!["SWE:STAT?"],
            "1".into(),
        ),
        (
            vec!["BURS:NCYC 5", "BURSt:NCYCles 5"],
            vec!["BURS:NCYC?"],
            nr3(5.0),
        ),
        (
            vec!["BURS:MODE GAT", "BURSt:MODE GATed"],
            vec!["BURS:MODE?"],
            "GAT".into(),
        ),
        (
            vec!["TRIG:SOUR BUS", "TRIGger:SOURce bus", "TRIG:SEQ:SOUR BUS"],
            vec!["TRIG:SOUR?"],
            "BUS".into(),
        ),
        (
            vec!["FUNC:SQU:DCYC 30", "FUNCtion:SQUare:DCYCle 30"],
            vec!["FUNC:SQU:DCYC?"],
            nr3(30.0),
        ),
        (
            vec!["FUNC:RAMP:SYMM 25", "FUNCtion:RAMP:SYMMetry 25"],
            vec!["FUNC:RAMP:SYMM?"],
            nr3(25.0),
        ),
        (
            vec!["PULS:PER 0.002", "PULSe:PERiod 2 MS"],
            vec!["PULS:PER?"],
            nr3(0.002),
        ),
        (
            vec!["FUNC:PULS:WIDT 1E-5", "FUNCtion:PULSe:WIDTh 10 US"],
            vec!["FUNC:PULS:WIDT?"],
            nr3(1e-5),
        ),
        (
            vec!["FUNC:PULS:HOLD DCYC", "FUNCtion:PULSe:HOLD DCYCle"],
            vec!["FUNC:PULS:HOLD?"],
            "DCYC".into(),
        ),
        (
            vec!["SYST:BEEP:STAT OFF", "SYSTem:BEEPer:STATe 0"],
            vec!["SYST:BEEP:STAT?"],
            "0".into(),
        ),
        (
            vec!["SYST:COMM:RLST RWL", "SYSTem:COMMunicate:RLSTate RWLock"],
            vec!["SYST:COMM:RLST?"],
            "RWL".into(),
        ),
    ]
}

fn scpi_error(m: &mut dyn Instrument, b: &mut Bench) -> i32 {
    let r = ask(m, b, "SYST:ERR?", Interface::Lan);
    r.split(',').next().unwrap().parse().unwrap()
}

#[test]
fn fgen_settings_round_trip_in_short_and_long_forms() {
    let mut m = FgenEmulator::new(FgenModel::A33220, "fgen_tcp");
    for (sets, queries, want) in fgen_table() {
        for set in &sets {
            let mut b = bench();
            m.handle("*RST", &mut b, Interface::Lan);
            tell(&mut m, &mut b, set, Interface::Lan);
            for q in &queries {
                assert_eq!(
                    ask(&mut m, &mut b, q, Interface::Lan),
                    want,
                    "`{set}` then `{q}`"
                );
            }
            assert_eq!(scpi_error(&mut m, &mut b), 0, "`{set}` queued an error");
        }
    }
}

/// (command out of range, the query, the clipped value it must read back).
fn fgen_out_of_range() -> Vec<(&'static str, &'static str, f64)> {
    vec![
        ("FREQ 30 MHZ", "FREQ?", 20e6),
        ("FREQ 1E-7", "FREQ?", 1e-6),
        ("VOLT 25", "VOLT?", 20.0),
        // The 20 mVpp floor into high impedance (10 mVpp into 50 Ω, doubled).
        ("VOLT 0.015", "VOLT?", 0.02),
        ("OUTP:LOAD 20000", "OUTP:LOAD?", 10e3),
        ("BURS:NCYC 60000", "BURS:NCYC?", 50_000.0),
        ("FUNC:SQU:DCYC 90", "FUNC:SQU:DCYC?", 80.0),
        ("FUNC:RAMP:SYMM 120", "FUNC:RAMP:SYMM?", 100.0),
    ]
}

#[test]
fn fgen_out_of_range_values_are_clipped_with_error_222() {
    let mut m = FgenEmulator::new(FgenModel::A33220, "fgen_tcp");
    for (cmd, query, clipped) in fgen_out_of_range() {
        let mut b = bench();
        m.handle("*RST;OUTP:LOAD INF;*CLS", &mut b, Interface::Lan);
        tell(&mut m, &mut b, cmd, Interface::Lan);
        let r = ask(&mut m, &mut b, "SYST:ERR?", Interface::Lan);
        assert!(r.starts_with("-222,\"Data out of range"), "`{cmd}` → {r}");
        assert_eq!(scpi_error(&mut m, &mut b), 0, "one error only");
        let v: f64 = ask(&mut m, &mut b, query, Interface::Lan).parse().unwrap();
        assert!(
            (v - clipped).abs() <= 1e-9 * clipped,
            "`{cmd}`: {v} vs {clipped}"
        );
        // EXE in the standard event status.
        m.handle("VOLT 0.015", &mut b, Interface::Lan);
        assert_eq!(ask(&mut m, &mut b, "*ESR?", Interface::Lan), "+16");
    }
}

#[test]
fn fgen_syntax_errors_limits_compound_commands_and_apply() {
    let mut m = FgenEmulator::new(FgenModel::A33220, "fgen_tcp");
    let lan = Interface::Lan;
    let mut b = bench();
    m.handle("*CLS", &mut b, lan);
    for (cmd, code) in [
        ("FOO 1", -113),
        ("FREQ", -109),
        ("FREQ 1,2", -108),
        ("FREQ 1 V", -131),
        ("FUNC:SQU:DCYC 30 HZ", -138),
        ("FUNC TRIANGLE", -224),
        ("OUTP MAYBE", -224),
        ("FREQ abc", -104),
        ("VOLT:UNIT DBM", -221), // dBm is undefined into high impedance... after the load is set
    ] {
        if code == -221 {
            m.handle("OUTP:LOAD INF", &mut b, lan);
        }
        m.handle(cmd, &mut b, lan);
        assert_eq!(scpi_error(&mut m, &mut b), code, "`{cmd}`");
        assert_eq!(scpi_error(&mut m, &mut b), 0);
    }
    assert_eq!(
        ask(&mut m, &mut b, "*ESR?", lan),
        "+48",
        "CME (bit 5) and EXE (bit 4)"
    );
    // MIN/MAX/DEF in sets and queries.
    m.handle("*RST", &mut b, lan);
    assert_eq!(ask(&mut m, &mut b, "FREQ? MIN", lan), scpi::nr3(1e-6));
    assert_eq!(ask(&mut m, &mut b, "FREQ? MAX", lan), scpi::nr3(20e6));
    assert_eq!(
        ask(&mut m, &mut b, "VOLT? MIN", lan),
        scpi::nr3(0.01),
        "into 50 Ω"
    );
    m.handle("FREQ MAX", &mut b, lan);
    assert_eq!(ask(&mut m, &mut b, "FREQ?", lan), scpi::nr3(20e6));
    m.handle("FREQ DEF", &mut b, lan);
    assert_eq!(ask(&mut m, &mut b, "FREQ?", lan), scpi::nr3(1000.0));
    // A compound command keeps the path: OFFS is VOLT:OFFS.
    m.handle("VOLT:UNIT VPP;OFFS 0.1", &mut b, lan);
    assert_eq!(ask(&mut m, &mut b, "VOLT:OFFS?", lan), scpi::nr3(0.1));
    // Several queries on a line: one response, `;`-separated.
    assert_eq!(ask(&mut m, &mut b, "OUTP?;OUTP:SYNC?", lan), "0;1");
    // The load rescales the displayed amplitude, not the output.
    m.handle("*RST;VOLT 1", &mut b, lan);
    m.handle("OUTP:LOAD INF", &mut b, lan);
    assert_eq!(ask(&mut m, &mut b, "VOLT?", lan), scpi::nr3(2.0));
    assert_eq!(
        ask(&mut m, &mut b, "VOLT? MIN", lan),
        scpi::nr3(0.02),
        "20 mVpp into high-Z"
    );
    // VRMS: a sine of 1 V rms is 2.828 Vpp (4 digits).
    m.handle("VOLT 1 VRMS", &mut b, lan);
    assert_eq!(ask(&mut m, &mut b, "VOLT?", lan), scpi::nr3(2.828));
    // APPLy sets function, frequency, amplitude and offset, and switches the output on.
    m.handle("APPL:SIN 2 KHZ, 0.5, 0.1", &mut b, lan);
    assert_eq!(
        ask(&mut m, &mut b, "APPL?", lan),
        format!(
            "\"SIN {},{},{}\"",
            scpi::nr3(2000.0),
            scpi::nr3(0.5),
            scpi::nr3(0.1)
        )
    );
    assert_eq!(ask(&mut m, &mut b, "OUTP?", lan), "1");
    assert_eq!(ask(&mut m, &mut b, "*OPC?", lan), "1");
    // The error queue holds 20; the 21st turns the last into -350.
    m.handle("*CLS", &mut b, lan);
    for _ in 0..25 {
        m.handle("FOO", &mut b, lan);
    }
    let codes: Vec<i32> = (0..21).map(|_| scpi_error(&mut m, &mut b)).collect();
    assert_eq!(codes[..19], [-113; 19]);
    assert_eq!(codes[19], -350);
    assert_eq!(codes[20], 0);
}

#[test]
fn the_rs232_model_ignores_everything_until_syst_rem() {
    let mut m = FgenEmulator::new(FgenModel::A33250, "fgen");
    let mut b = bench();
    let rs = Interface::Rs232;
    assert!(m.handle("*IDN?", &mut b, rs).is_empty());
    m.handle("FREQ 500", &mut b, rs);
    assert_eq!(b.fgen.freq_hz, 1000.0);
    m.handle("SYST:REM", &mut b, rs);
    assert!(ask(&mut m, &mut b, "*IDN?", rs).contains("33250A"));
    // The 33250A's floor into high-Z is 2 mVpp; it has no PM.
    m.handle("OUTP:LOAD INF", &mut b, rs);
    assert_eq!(ask(&mut m, &mut b, "VOLT? MIN", rs), scpi::nr3(0.002));
    m.handle("PM:STAT OFF", &mut b, rs);
    assert_eq!(
        ask(&mut m, &mut b, "SYST:ERR?", rs),
        "-113,\"Undefined header\""
    );
}

// ---------------------------------------------------------------- Prologix

#[test]
fn the_prologix_adapter_speaks_its_plus_plus_commands() {
    let mut a = prologix::PrologixAdapter::new(8);
    let mut b = bench();
    let rs = Interface::Rs232;
    assert_eq!(
        a.handle("++ver", &mut b, rs),
        vec!["Prologix GPIB-USB Controller version 6.107\r\n"]
    );
    assert_eq!(a.handle("++addr", &mut b, rs), vec!["10\r\n"]);
    // Nobody listens at address 10.
    assert!(a.handle("*IDN?", &mut b, rs).is_empty());
    assert!(a.handle("++read eoi", &mut b, rs).is_empty());
    a.handle("++addr 8", &mut b, rs);
    assert_eq!(a.handle("++addr", &mut b, rs), vec!["8\r\n"]);
    // The SR830 answers on GPIB only after OUTX 1; ++auto 0 needs ++read.
    a.handle("OUTX 1", &mut b, rs);
    assert!(a.handle("*IDN?", &mut b, rs).is_empty());
    let r = a.handle("++read eoi", &mut b, rs);
    assert_eq!(r.len(), 1);
    assert!(r[0].starts_with("Stanford_Research_Systems,SR830") && r[0].ends_with('\n'));
    // ++auto 1: the reply comes back at once; ++eot_enable appends the EOI character.
    a.handle("++auto 1", &mut b, rs);
    a.handle("++eot_enable 1", &mut b, rs);
    a.handle("++eot_char 35", &mut b, rs);
    let r = a.handle("SENS?", &mut b, rs);
    assert_eq!(r, vec!["26\n#".to_string()]);
    // ESC-escaped characters reach the instrument unescaped.
    a.handle("++auto 0", &mut b, rs);
    a.handle("PHAS \u{1b}+12.5", &mut b, rs);
    a.handle("PHAS?", &mut b, rs);
    assert_eq!(
        a.handle("++read eoi", &mut b, rs),
        vec!["12.50\n#".to_string()]
    );
    assert_eq!(
        a.handle("++frob", &mut b, rs),
        vec!["Unrecognized command\r\n"]
    );
    // A line ends at an unescaped terminator only.
    let mut rx = b"PHAS 1\x1b\r2\nX".to_vec();
    assert_eq!(a.take_line(&mut rx).unwrap(), b"PHAS 1\x1b\r2".to_vec());
    assert_eq!(rx, b"X");
}
