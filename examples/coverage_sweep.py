#!/usr/bin/env python3
"""Queue a three-coverage sweep on a running shaker daemon and wait for it: a_l and a_c at 80 Hz
at bead coverages c = 0.25 and 0.50 (the paper's two) and 0.375 between them, one protocol
script per coverage, run one after another from the queue.

    shaker daemon --config shaker.toml &                 # another terminal
    pip install ./python
    python3 examples/coverage_sweep.py                   # $SHAKER_SOCKET or shaker-data/shaker.sock
    python3 examples/coverage_sweep.py --tcp 127.0.0.1:7878 --token-file operator.token

Prints one line per coverage as its run ends and, at the end, the table as JSON (``--json``).
On the bead layer each search takes CPU-minutes per trial; with ``[backend] layer = "synthetic"``
in the daemon's config the same sweep runs in seconds (its thresholds are the stand-in's, not
physics: the synthetic layer has no coverage, each set_coverage only reseeds it).
"""

import argparse
import json
import sys

from shaker_client import Client, DaemonError

# The search of each threshold: the Psi search of the scans, in [lo_g, hi_g] at FREQ_HZ; its
# interval width and trial cap are the daemon's `[script]` settings.
SCRIPT = """\
// a_l and a_c at {freq_hz} Hz at coverage {coverage} (queued by examples/coverage_sweep.py).
set_coverage({coverage});
let a_l = find_a_l(#{{ freq_hz: {freq_hz}, lo_g: {lo_g}, hi_g: {hi_g} }});
let a_c = find_a_c(#{{ freq_hz: {freq_hz}, lo_g: {lo_g}, hi_g: {hi_g} }});
record("thresholds", #{{ coverage: {coverage}, freq_hz: {freq_hz},
                         a_l_g: a_l.estimate_g, a_l_ci95_g: a_l.ci95_g, a_l_trials: a_l.trials,
                         a_c_g: a_c.estimate_g, a_c_ci95_g: a_c.ci95_g, a_c_trials: a_c.trials }});
"""


def thresholds(entry):
    """The `thresholds` record of a finished script run's history entry."""
    for r in entry.results.get("records", []):
        if r["name"] == "thresholds":
            return r["value"]
    raise ValueError(f"run {entry.uid}: no `thresholds` record in {entry.results}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--socket", help="the daemon's unix socket")
    ap.add_argument("--tcp", help="the daemon's loopback TCP listener, HOST:PORT")
    ap.add_argument("--token-file", help="a file holding the daemon's token (TCP)")
    ap.add_argument("--coverages", default="0.25,0.375,0.50")
    ap.add_argument("--freq-hz", type=float, default=80.0)
    ap.add_argument("--range-g", default="0.80,1.00", help="the searches' prior range, g")
    ap.add_argument("--seed", type=int, default=1,
                    help="the first coverage's seed; the next ones take the next seeds")
    ap.add_argument("--timeout-s", type=float, default=None, help="give up waiting after this")
    ap.add_argument("--json", action="store_true", help="print the table as JSON at the end")
    a = ap.parse_args()
    lo_g, hi_g = (float(x) for x in a.range_g.split(","))
    coverages = [float(c) for c in a.coverages.split(",")]

    client = Client(a.socket, tcp=a.tcp, token_file=a.token_file)
    uids = []
    for i, c in enumerate(coverages):
        text = SCRIPT.format(coverage=c, freq_hz=a.freq_hz, lo_g=lo_g, hi_g=hi_g)
        # The daemon knows a script by its file name (.rhai); the name is the queue's label.
        queued = client.queue_item_add(
            text, protocol_path=f"coverage-sweep/c{c:.3f}.rhai", name=f"coverage {c}",
            seed=a.seed + i,
        )
        uids.append(queued.item.uid)
        print(f"queued {queued.item.uid}: coverage {c}", file=sys.stderr)
    client.queue_start()

    rows = []
    for c, uid in zip(coverages, uids):
        entry = client.wait(uid, timeout_s=a.timeout_s)
        if entry.outcome.value != "completed":
            raise SystemExit(f"coverage {c}: run {uid} {entry.outcome.value}: {entry.reason}")
        t = thresholds(entry)
        rows.append(t)
        print(
            f"c = {c:5.3f}: a_l = {t['a_l_g']:.4f} g [{t['a_l_ci95_g'][0]:.4f}, "
            f"{t['a_l_ci95_g'][1]:.4f}] ({t['a_l_trials']} trials), a_c = {t['a_c_g']:.4f} g "
            f"[{t['a_c_ci95_g'][0]:.4f}, {t['a_c_ci95_g'][1]:.4f}] ({t['a_c_trials']} trials)",
            file=sys.stderr,
        )
    if a.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    try:
        main()
    except DaemonError as e:
        raise SystemExit(f"the daemon said: {e}")
