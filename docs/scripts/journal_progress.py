#!/usr/bin/env python3
"""How far each search of a scan journal has come: trials, positives, the Γ range tried and the
rig and wall time spent, per (frequency, threshold).

    python3 docs/scripts/journal_progress.py JOURNAL.jsonl
"""
import json
import sys
from collections import defaultdict


def main(path):
    rows = defaultdict(list)
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                t = json.loads(line)
            except json.JSONDecodeError as e:
                sys.exit(f"{path}:{n}: not a JSON line: {e}")
            rows[(t["freq_hz"], t["kind"])].append(t)
    print("| f (Hz) | search | trials | positive | Γ tried (g) | rig s | wall s |")
    print("|---|---|---|---|---|---|---|")
    total_wall = 0.0
    for (f, kind), ts in sorted(rows.items()):
        g = [t["accel_g"] for t in ts if t.get("accel_g") is not None]
        wall = sum(t.get("wall_s") or 0.0 for t in ts)
        total_wall += wall
        rig = sum(t["rig_time_s"] for t in ts)
        pos = sum(1 for t in ts if t["positive"])
        span = f"{min(g):.3f}–{max(g):.3f}" if g else "—"
        print(f"| {f:g} | {kind} | {len(ts)} | {pos} | {span} | {rig:.0f} | {wall:.0f} |")
    print(f"\n{sum(len(v) for v in rows.values())} trials, {total_wall:.0f} s of trial wall time")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
