#!/usr/bin/env python3
"""The control-loop tables of docs/benchmarks.md ("Control loop"), from `shaker sim control`.

    cargo build --release --bin shaker
    python3 docs/scripts/control_tables.py [--shaker target/release/shaker]

Prints two Markdown tables: the loop holding Γ at 3 frequencies × 3 amplitudes, 60 s runs with
1 %/min amplifier gain drift, the worst of seeds 1–3 in each column; and the ±5 % gain steps at
t = 20 s (0.93 g, 40 s, seed 1, 1 %/min drift). The runs are in virtual time and deterministic:
any build of the same source prints the same numbers.
"""
import argparse
import json
import subprocess
import sys

FREQS_HZ = [40, 80, 140]
ACCELS_G = [0.5, 0.93, 2.5]
SEEDS = [1, 2, 3]
STEPS = ["-5@20", "5@20"]


def run(shaker, *args):
    out = subprocess.run(
        [shaker, "sim", "control", *args, "--json"],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


def holding_table(shaker):
    print(
        "| f (Hz) | Γ (g) | rms_error_pct (worst of seeds 1–3) | overshoot_pct (worst) "
        "| max_error_pct (worst) | settle after ramp end (s, worst) |"
    )
    print("|---|---|---|---|---|---|")
    for f in FREQS_HZ:
        for a in ACCELS_G:
            runs = [
                run(
                    shaker,
                    "--freq", str(f),
                    "--accel", str(a),
                    "--duration", "60",
                    "--seed", str(s),
                    "--gain-drift-pct-per-min", "1",
                )
                for s in SEEDS
            ]
            for r in runs:
                if r["aborted"]:
                    sys.exit(f"{f} Hz, {a} g aborted: {r['abort_reason']}")
            worst = lambda key: max(r[key] for r in runs)  # noqa: E731
            print(
                f"| {f} | {a} | {worst('rms_error_pct'):.3f} | {worst('overshoot_pct'):.3f} "
                f"| {worst('max_error_pct'):.2f} | {worst('settle_after_ramp_s'):.3f} |"
            )


def gain_step_table(shaker):
    print("| f (Hz) | step | recovery to ±0.1 % (s) | largest excess in 2 s after the step (%) |")
    print("|---|---|---|---|")
    for f in FREQS_HZ:
        for step in STEPS:
            r = run(
                shaker,
                "--freq", str(f),
                "--accel", "0.93",
                "--duration", "40",
                "--seed", "1",
                "--gain-drift-pct-per-min", "1",
                f"--gain-step={step}",
            )
            rec, over = r["gain_step_recovery_s"], r["gain_step_overshoot_pct"]
            if rec is None or over is None:
                sys.exit(f"{f} Hz, step {step}: no recovery recorded")
            print(f"| {f} | {step} | {rec:.3f} | {over:.3f} |")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shaker", default="target/release/shaker")
    a = p.parse_args()
    holding_table(a.shaker)
    print()
    gain_step_table(a.shaker)


if __name__ == "__main__":
    main()
