#!/usr/bin/env python3
"""A third-party client against the emulated instruments.

Runs PyMeasure's own SR830 and Agilent33220A instrument classes, unchanged, over PyVISA with the
pure-Python pyvisa-py backend, against `shaker sim instruments`: the 33220A on its LAN socket
(TCPIP::127.0.0.1::PORT::SOCKET), the SR830 on its RS-232 pty (ASRL<path>::INSTR) and on GPIB
behind the emulated Prologix adapter (PRLGX-ASRL0::<path>::INTFC, GPIB0::<addr>::INSTR). Every
property is set and read back; the instruments' own error reporting (the SR830's *ESR?, the
33220A's SYST:ERR?) must stay clean for what the library sends, and show the documented error
for a value out of range.

Usage: pymeasure-emulators.py PATH/TO/shaker
Versions are pinned in .ci/run (pymeasure 0.16.0, pyvisa 1.16.2, pyvisa-py 0.8.1, pyserial 3.5).
"""

import json
import math
import subprocess
import sys
import time
import traceback

from pymeasure.instruments.agilent import Agilent33220A
from pymeasure.instruments.srs import SR830

results = []


def check(name, cond, detail=""):
    results.append((name, bool(cond)))
    mark = "PASS" if cond else "FAIL"
    print(f"{mark} {name} {detail}".rstrip(), flush=True)


def close(a, b, rel=1e-6, abs_=1e-12):
    return abs(a - b) <= rel * max(abs(a), abs(b)) + abs_


def run_fgen(address):
    host, port = address.split(":")
    fg = Agilent33220A(
        f"TCPIP::{host}::{port}::SOCKET",
        visa_library="@py",
        read_termination="\n",
        write_termination="\n",
        timeout=3000,
    )
    check("33220A id", "33220A" in fg.id, fg.id)
    fg.write("*RST;*CLS")
    fg.write("OUTP:LOAD INF")
    for shape, short in [("SQUARE", "SQU"), ("RAMP", "RAMP"), ("PULSE", "PULS"), ("SINUSOID", "SIN")]:
        fg.shape = shape
        check(f"33220A shape {shape}", fg.shape == short, fg.shape)
    fg.frequency = 80.0
    check("33220A frequency", close(fg.frequency, 80.0), fg.frequency)
    fg.amplitude_unit = "VPP"
    check("33220A amplitude unit", fg.amplitude_unit == "VPP", fg.amplitude_unit)
    fg.amplitude = 1.0
    check("33220A amplitude", close(fg.amplitude, 1.0), fg.amplitude)
    fg.offset = 0.1
    check("33220A offset", close(fg.offset, 0.1), fg.offset)
    check("33220A voltage high", close(fg.voltage_high, 0.6), fg.voltage_high)
    check("33220A voltage low", close(fg.voltage_low, -0.4), fg.voltage_low)
    fg.voltage_high = 0.7
    check("33220A set high", close(fg.amplitude, 1.1) and close(fg.offset, 0.15),
          f"{fg.amplitude} {fg.offset}")
    fg.offset = 0.0
    fg.amplitude = 1.0
    fg.square_dutycycle = 30
    check("33220A square duty cycle", close(fg.square_dutycycle, 30), fg.square_dutycycle)
    fg.ramp_symmetry = 25
    check("33220A ramp symmetry", close(fg.ramp_symmetry, 25), fg.ramp_symmetry)
    fg.pulse_period = 2e-3
    check("33220A pulse period", close(fg.pulse_period, 2e-3), fg.pulse_period)
    fg.pulse_width = 1e-5
    check("33220A pulse width", close(fg.pulse_width, 1e-5), fg.pulse_width)
    fg.pulse_dutycycle = 20
    check("33220A pulse duty cycle", close(fg.pulse_dutycycle, 20), fg.pulse_dutycycle)
    fg.pulse_transition = 1e-8
    check("33220A pulse transition", close(fg.pulse_transition, 1e-8), fg.pulse_transition)
    fg.pulse_hold = "DCYC"
    check("33220A pulse hold", fg.pulse_hold == "DCYC", fg.pulse_hold)
    fg.burst_state = True
    check("33220A burst on", fg.burst_state is True or fg.burst_state == 1, fg.burst_state)
    fg.burst_mode = "GATED"
    check("33220A burst mode", fg.burst_mode == "GAT", fg.burst_mode)
    fg.burst_ncycles = 5
    check("33220A burst cycles", int(fg.burst_ncycles) == 5, fg.burst_ncycles)
    fg.burst_state = False
    fg.trigger_source = "BUS"
    check("33220A trigger source", fg.trigger_source == "BUS", fg.trigger_source)
    fg.trigger_state = True
    check("33220A trigger output", fg.trigger_state in (True, 1), fg.trigger_state)
    fg.trigger()
    fg.beeper_state = False
    check("33220A beeper", fg.beeper_state in (False, 0), fg.beeper_state)
    fg.beep()
    fg.remote_local_state = "REMOTE"
    fg.output = True
    check("33220A output on", fg.output in (True, 1), fg.output)
    fg.output = False
    check("33220A output off", fg.output in (False, 0), fg.output)
    errors = fg.check_errors()
    check("33220A no errors from what PyMeasure sent", errors == [], errors)
    # Below the 20 mVpp floor into high impedance: clipped, -222.
    fg.write("VOLT 0.015")
    errors = fg.check_errors()
    check("33220A 15 mVpp into high-Z -> -222", len(errors) == 1 and int(errors[0][0]) == -222, errors)
    check("33220A clipped to 20 mVpp", close(fg.amplitude, 0.02), fg.amplitude)
    fg.write("FOO")
    errors = fg.check_errors()
    check("33220A unknown header -> -113", [int(e[0]) for e in errors] == [-113], errors)
    fg.shutdown()


def run_sr830(path):
    li = SR830(f"ASRL{path}::INSTR", visa_library="@py", read_termination="\r",
               write_termination="\n", timeout=3000)
    li.write("OUTX0")
    check("SR830 id", "SR830" in li.id, li.id)
    li.clear()
    li.ask("*ESR?")
    li.reference_source = "Internal"
    check("SR830 reference source", li.reference_source == "Internal", li.reference_source)
    li.sine_voltage = 0.5
    check("SR830 sine voltage", close(li.sine_voltage, 0.5), li.sine_voltage)
    li.frequency = 1234.5678
    check("SR830 frequency (5 digits)", close(li.frequency, 1234.6), li.frequency)
    li.frequency = 80.0
    li.phase = 45.5
    check("SR830 phase", close(li.phase, 45.5), li.phase)
    li.phase = 0
    for s in [2e-9, 1e-3, 0.1, 1.0]:
        li.sensitivity = s
        check(f"SR830 sensitivity {s}", close(li.sensitivity, s), li.sensitivity)
    for tc in [1e-5, 0.03, 3.0]:
        li.time_constant = tc
        check(f"SR830 time constant {tc}", close(li.time_constant, tc), li.time_constant)
    for slope in [6, 12, 18, 24]:
        li.filter_slope = slope
        check(f"SR830 filter slope {slope}", li.filter_slope == slope, li.filter_slope)
    li.filter_synchronous = True
    check("SR830 synchronous filter", li.filter_synchronous is True, li.filter_synchronous)
    li.filter_synchronous = False
    li.harmonic = 2
    check("SR830 harmonic", int(li.harmonic) == 2, li.harmonic)
    li.harmonic = 1
    for name, values in [
        ("input_config", SR830.INPUT_CONFIGS),
        ("input_grounding", SR830.INPUT_GROUNDINGS),
        ("input_coupling", SR830.INPUT_COUPLINGS),
        ("input_notch_config", SR830.INPUT_NOTCH_CONFIGS),
        ("reference_source_trigger", SR830.REFERENCE_SOURCE_TRIGGER),
    ]:
        for v in reversed(values):
            setattr(li, name, v)
            got = getattr(li, name)
            check(f"SR830 {name} {v}", got == v, got)
    li.input_config = "A"
    li.input_notch_config = "None"
    li.input_coupling = "AC"
    for r in SR830.RESERVE_VALUES:
        li.reserve = r
        check(f"SR830 reserve {r}", li.reserve == r, li.reserve)
    li.reserve = "Normal"
    # DDEF? i answers "j,k" (display, ratio: manual p. 5-8), so PyMeasure 0.16's getter hands back
    # the pair unmapped, as it does on a real SR830: R is display 1 of CH1, Theta display 1 of CH2.
    li.channel1 = "R"
    check("SR830 channel 1 display (DDEF? 1 -> 1,0)", li.channel1 == [1.0, 0.0], li.channel1)
    li.channel2 = "Theta"
    check("SR830 channel 2 display (DDEF? 2 -> 1,0)", li.channel2 == [1.0, 0.0], li.channel2)
    li.channel1 = "X"
    check("SR830 channel 1 display X (DDEF? 1 -> 0,0)", li.channel1 == [0.0, 0.0], li.channel1)
    li.aux_out_1 = 1.25
    check("SR830 aux out 1", close(li.aux_out_1, 1.25), li.aux_out_1)
    check("SR830 aux in 1", close(li.aux_in_1, 0.0), li.aux_in_1)
    li.sensitivity = 1.0
    li.time_constant = 0.01
    time.sleep(0.2)
    x, y, r, th = li.x, li.y, li.magnitude, li.theta
    check("SR830 X, Y, R, theta consistent", close(r, math.hypot(x, y), rel=1e-3, abs_=1e-5),
          f"{x} {y} {r} {th}")
    snap = li.snap("X", "Y", "R", "THETA", "FREQUENCY")
    check("SR830 SNAP? 5 items", len(snap) == 5 and close(snap[4], 80.0), snap)
    check("SR830 LIA status", int(li.lia_status) >= 0, li.lia_status)
    check("SR830 error status", int(li.err_status) == 0, li.err_status)
    check("SR830 status byte", int(li.status) & 0b11 == 0b11, li.status)
    # OEXP i,x,k takes the expand *index* k = 0, 1, 2 (x1, x10, x100; manual p. 5-9) and OEXP? i
    # answers "x,k"; PyMeasure's set_scaling passes its `expand` argument through as k, so
    # expand=1 selects x10, which get_scaling reports as 10.
    li.set_scaling("X", 10.0, 1)
    check("SR830 scaling (OEXP 1,10.00,1 -> x10)", li.get_scaling("X") == (10.0, 10),
          li.get_scaling("X"))
    li.set_scaling("X", 0.0, 1)
    li.auto_offset("R")
    li.set_scaling("R", 0.0, 1)
    li.auto_phase()
    li.auto_gain()
    li.auto_reserve()
    li.sensitivity = 1.0
    check("SR830 out of range?", li.is_out_of_range() in (True, False))
    li.quick_range()
    check("SR830 quick_range leaves R in range", abs(li.magnitude) <= li.sensitivity,
          f"{li.magnitude} {li.sensitivity}")
    li.sample_frequency = 512
    check("SR830 sample frequency", li.sample_frequency == 512, li.sample_frequency)
    li.reset_buffer()
    li.start_scan()
    time.sleep(0.1)
    n = li.buffer_count
    check("SR830 buffer fills at the sample rate", 20 <= n <= 200, n)
    li.pause_scan()
    li.save_setup(1)
    li.load_setup(1)
    esr = int(li.ask("*ESR?"))
    check("SR830 no command or execution error from what PyMeasure sent", esr & 0x30 == 0, esr)
    # set_scaling(..., 10) sends k = 10, outside 0-2: an execution error, and nothing changes.
    li.set_scaling("X", 50.0, 10)
    esr = int(li.ask("*ESR?"))
    check("SR830 OEXP 1,50.00,10 -> EXE (bit 4), offset kept", esr == 16
          and li.get_scaling("X") == (0.0, 10), f"{esr} {li.get_scaling('X')}")
    li.write("SENS 27")
    esr = int(li.ask("*ESR?"))
    check("SR830 SENS 27 -> EXE (bit 4)", esr == 16, esr)
    li.write("FOO 1")
    esr = int(li.ask("*ESR?"))
    check("SR830 unknown command -> CMD (bit 5)", esr == 32, esr)
    li.reset()
    check("SR830 *RST: sine out 1.000 V rms", close(li.sine_voltage, 1.0), li.sine_voltage)
    li.sine_voltage = 0.004
    li.shutdown()


def run_sr830_gpib(path, address):
    """The SR830 on GPIB behind the emulated Prologix GPIB-USB, through pyvisa-py's own Prologix
    support (PRLGX-ASRL interface + GPIB INSTR: ++mode/++auto/++eos/++eoi/++addr/++read eoi)."""
    import pyvisa

    rm = pyvisa.ResourceManager("@py")
    intfc = rm.open_resource(f"PRLGX-ASRL0::{path}::INTFC", timeout=3000)
    # The interface session ends reads at LF (EOI); pyvisa-py's Prologix INSTR session takes no
    # termination attributes of its own.
    li = SR830(f"GPIB0::{address}::INSTR", visa_library="@py", timeout=3000)
    # Replies go to the interface Setup selects, whichever received the query; the manual asks
    # every program to start with OUTX (PyMeasure's class does not send it).
    li.write("OUTX1")
    check("SR830 over GPIB id", "SR830" in li.id, li.id)
    li.clear()
    li.ask("*ESR?")
    li.frequency = 123.456
    check("SR830 over GPIB frequency (5 digits)", close(li.frequency, 123.46), li.frequency)
    li.sensitivity = 0.01
    check("SR830 over GPIB sensitivity", close(li.sensitivity, 0.01), li.sensitivity)
    li.harmonic = 3
    check("SR830 over GPIB harmonic", int(li.harmonic) == 3, li.harmonic)
    li.harmonic = 1
    snap = li.snap("R", "THETA", "FREQUENCY")
    check("SR830 over GPIB SNAP? 3 items", len(snap) == 3 and close(snap[2], 123.46), snap)
    esr = int(li.ask("*ESR?"))
    check("SR830 over GPIB no errors from what PyMeasure sent", esr & 0x30 == 0, esr)
    li.write("OFLT 20")
    esr = int(li.ask("*ESR?"))
    check("SR830 over GPIB OFLT 20 -> EXE (bit 4)", esr == 16, esr)
    li.shutdown()
    intfc.close()


def main():
    shaker = sys.argv[1]
    emu = subprocess.Popen(
        [shaker, "sim", "instruments", "--json", "--plant", "linear", "--seed", "3"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    try:
        paths = json.loads(emu.stdout.readline())
        print(f"emulators: {paths}", flush=True)
        for name, run, args in [
            ("33220A", run_fgen, (paths["fgen_tcp"],)),
            ("SR830", run_sr830, (paths["sr830"],)),
            ("SR830 over GPIB", run_sr830_gpib, (paths["sr830_gpib"], paths["sr830_gpib_address"])),
        ]:
            try:
                run(*args)
            except Exception:
                traceback.print_exc()
                check(f"{name} session ran to the end", False)
    finally:
        try:
            emu.stdin.write("quit\n")
            emu.stdin.flush()
            emu.wait(timeout=5)
        except Exception:
            emu.kill()
    passed = sum(1 for _, ok in results if ok)
    failed = len(results) - passed
    print(f"{passed} passed, {failed} failed")
    sys.exit(0 if failed == 0 and passed > 0 else 1)


if __name__ == "__main__":
    main()
