#!/usr/bin/env python3
"""The paper-scale scan's wall time on a Slurm cluster, computed from a scan journal's measured
per-trial costs and the batched search's round counts (docs/benchmarks.md, "Batched search").

    python3 docs/scripts/cluster_estimate.py JOURNAL.jsonl [--cores 256] [--al-k 32 --al-rounds 5.6]
        [--ac-k 8 --ac-rounds 5.3] [--quench-extra-cpu-s 68.7] [--latency-s 10] [--draws 2000]
        [--keep-first]

Model. Each trial is one Slurm job on one core. A job pays the trial's cost as the journal
measured it (its thread CPU time `cpu_s`; for lines without it, `wall_s` scaled by the journal's
median cpu_s/wall_s, or by --cpu-per-wall) plus the full quench a job of its own pays instead of
a branch of the pool (--quench-extra-cpu-s: 25 s of 2 g gas less the pool's 1 s, from the
measured CPU of the paper-scale 2 g gas, docs/benchmarks.md), plus a queue latency per round.
The six a_l searches run k_l trials a round and the six a_c searches k_c, all at once
(6 k_l + 6 k_c cores); a round lasts as long as its slowest job. Each search's rounds are drawn
as the round count's floor or ceiling with the mean given; each job's cost is drawn from the
journal's trials of that kind (positive and negative as they came, the journal's trials lying
where a search puts them). A frequency's first trial of a local scan also pays the pool's first
gas (25 s at 2 g), which a job's own quench replaces: trials with index 0 are left out
(--keep-first keeps them). The scan's wall time is its slowest search's. Printed: the median and
the 90th percentile over --draws seeded draws.
"""
import argparse
import json
import math
import random
import statistics
import sys


def read(path):
    out = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as e:
                sys.exit(f"{path}:{n}: not a JSON line: {e}")
    return out


def costs(trials, kind, cpu_per_wall, keep_first):
    c = []
    for t in trials:
        if t["kind"] != kind or (t["index"] == 0 and not keep_first):
            continue
        if t.get("cpu_s") is not None:
            c.append(t["cpu_s"])
        elif t.get("wall_s") is not None and cpu_per_wall is not None:
            c.append(t["wall_s"] * cpu_per_wall)
    return c


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("journal")
    p.add_argument("--cores", type=int, default=256)
    p.add_argument("--al-k", type=int, default=32)
    p.add_argument("--al-rounds", type=float, default=5.6)
    p.add_argument("--ac-k", type=int, default=8)
    p.add_argument("--ac-rounds", type=float, default=5.3)
    p.add_argument("--quench-extra-cpu-s", type=float, default=68.7)
    p.add_argument("--latency-s", type=float, default=10.0)
    p.add_argument("--cpu-per-wall", type=float, default=None)
    p.add_argument("--frequencies", type=int, default=6)
    p.add_argument("--draws", type=int, default=2000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--keep-first", action="store_true")
    a = p.parse_args()

    trials = read(a.journal)
    ratios = [t["cpu_s"] / t["wall_s"] for t in trials
              if t.get("cpu_s") is not None and t.get("wall_s")]
    cpu_per_wall = a.cpu_per_wall
    if cpu_per_wall is None and ratios:
        cpu_per_wall = statistics.median(ratios)
    jobs = a.frequencies * (a.al_k + a.ac_k)
    if jobs > a.cores:
        sys.exit(f"{jobs} jobs a round need more than {a.cores} cores")
    pools = {
        "a_l_trial": costs(trials, "a_l_trial", cpu_per_wall, a.keep_first),
        "a_c_trial": costs(trials, "a_c_trial", cpu_per_wall, a.keep_first),
    }
    # A kind the journal has no trial of yet takes the other kind's costs (said below).
    borrowed = [k for k, v in pools.items() if not v]
    if len(borrowed) == 2:
        sys.exit(f"{a.journal}: no trial with a cost (cpu_s, or wall_s and --cpu-per-wall)")
    for k in borrowed:
        pools[k] = pools["a_l_trial" if k == "a_c_trial" else "a_c_trial"]

    rng = random.Random(a.seed)

    def rounds(mean):
        lo = math.floor(mean)
        return lo + (1 if rng.random() < mean - lo else 0)

    def search(kind, k, mean_rounds):
        s = 0.0
        for _ in range(rounds(mean_rounds)):
            s += max(rng.choice(pools[kind]) for _ in range(k)) + a.quench_extra_cpu_s + a.latency_s
        return s

    walls = []
    for _ in range(a.draws):
        w = max(
            [search("a_l_trial", a.al_k, a.al_rounds) for _ in range(a.frequencies)]
            + [search("a_c_trial", a.ac_k, a.ac_rounds) for _ in range(a.frequencies)]
        )
        walls.append(w)
    walls.sort()
    med = walls[len(walls) // 2]
    p90 = walls[int(0.9 * len(walls))]
    n_cpu = sum(1 for t in trials if t.get("cpu_s") is not None)
    print(f"journal: {len(trials)} trials ({n_cpu} with cpu_s; cpu/wall "
          f"{'%.3f' % cpu_per_wall if cpu_per_wall is not None else 'n/a'} for the others)")
    for k, v in pools.items():
        note = " (borrowed: none of this kind yet)" if k in borrowed else ""
        print(f"  {k}: {len(v)} costs, median {statistics.median(v):.1f} CPU-s, "
              f"max {max(v):.1f}{note}")
    print(f"cluster: {a.cores} cores, {jobs} jobs a round; a_l k={a.al_k} x {a.al_rounds} rounds, "
          f"a_c k={a.ac_k} x {a.ac_rounds} rounds; +{a.quench_extra_cpu_s} CPU-s quench and "
          f"{a.latency_s} s latency per job round")
    print(f"scan wall: median {med / 60:.1f} min, 90th percentile {p90 / 60:.1f} min "
          f"({a.draws} draws, seed {a.seed})")


if __name__ == "__main__":
    main()
