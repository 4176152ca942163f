"""The readers give the numbers the tools that wrote the files give: ``shaker scan --json`` for
scan.json, scan.csv and the trial journal; the daemon's history, trial journal and its own
demodulation (``/control``'s ``gamma_measured_g``) for a run's MCAP recording."""

import json
import math
import subprocess

import numpy as np
import pytest

from conftest import shaker_bin
from shaker_client import (
    Client,
    journal_records,
    messages as m,
    read_recording,
    read_scan_csv,
    read_scan_json,
    read_trial_journal,
    scan_rows,
    scan_trials,
)

# Three frequencies, a few trials per threshold (synthetic backend: seconds).
SCAN = """
name = "readers"
frequencies_hz = [40, 80, 120]
[quench]
accel_g = 2.0
duration_s = 20.0
settle_max_s = 30.0
[a_l]
range_g = [0.60, 1.05]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }
persist_s = 15.0
[a_c]
range_g = [0.60, 1.05]
window_s = 15.0
[search]
ci95_width_g = 0.02
max_trials = 12
"""


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    """`shaker scan FILE --backend synthetic --json --out DIR --journal J`: its stdout and dir."""
    d = tmp_path_factory.mktemp("scan")
    f = d / "readers.toml"
    f.write_text(SCAN)
    p = subprocess.run(
        [str(shaker_bin()), "scan", str(f), "--backend", "synthetic", "--seed", "7", "--json",
         "--out", str(d / "out"), "--journal", str(d / "trials.jsonl")],
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout), d


def test_scan_json_reads_as_shaker_scan_json_prints_it(scanned):
    doc, d = scanned
    df = read_scan_json(d / "out" / "scan.json")
    assert df.attrs["name"] == doc["name"] == "readers"
    assert df.attrs["f_t_hz"] == doc["f_t_hz"]
    assert list(df["freq_hz"]) == [r["freq_hz"] for r in doc["results"]] == [40, 80, 120]
    for row, r in zip(df.to_dict("records"), doc["results"]):
        for t in ("a_l", "a_c"):
            # Exactly the printed numbers: both are the same f64s through JSON.
            assert row[f"{t}_g"] == r[t]["estimate"]
            assert [row[f"{t}_lo_g"], row[f"{t}_hi_g"]] == r[t]["ci95"]
            assert row[f"{t}_trials"] == r[t]["trials"] == len(r[t]["trial_log"])
            assert row[f"{t}_converged"] == r[t]["converged"]
    # The document itself (a history entry's `results`) reads the same.
    assert scan_rows(doc) == df.to_dict("records")


def test_scan_csv_reads_as_shaker_scan_json_prints_it_to_its_five_decimals(scanned):
    doc, d = scanned
    df = read_scan_csv(d / "out" / "scan.csv")
    assert len(df) == len(doc["results"])
    for row, r in zip(df.to_dict("records"), doc["results"]):
        assert row["freq_hz"] == r["freq_hz"]
        for t in ("a_l", "a_c"):
            est = r[t]
            for col, want in ((f"{t}_g", est["estimate"]), (f"{t}_lo_g", est["ci95"][0]),
                              (f"{t}_hi_g", est["ci95"][1])):
                # scan.csv writes {:.5}: half a unit of the fifth decimal.
                assert abs(row[col] - want) <= 0.5e-5 + 1e-12, (col, row[col], want)
            assert row[f"{t}_trials"] == est["trials"]


def test_the_trial_journal_holds_every_trial_of_the_searches(scanned):
    doc, d = scanned
    j = read_trial_journal(d / "trials.jsonl")
    logged = scan_trials(doc)
    assert len(j) == len(logged) == sum(r["a_l"]["trials"] + r["a_c"]["trials"]
                                        for r in doc["results"])
    for (f, t), trials in logged.groupby(["freq_hz", "threshold"]):
        mine = j[(j.freq_hz == f) & (j.threshold == t)].sort_values("index")
        assert list(mine["index"]) == list(range(len(trials)))
        assert list(mine["accel_g"]) == list(trials["accel_g"])
        assert list(mine["positive"]) == list(trials["positive"])


def test_a_torn_last_journal_line_is_dropped_and_a_bad_one_elsewhere_named(tmp_path):
    p = tmp_path / "t.jsonl"
    p.write_text('{"a": 1}\n{"a": 2}\n{"a": ')
    assert journal_records(p) == [{"a": 1}, {"a": 2}]
    p.write_text('{"a": 1}\nnot json\n{"a": 2}\n')
    with pytest.raises(ValueError, match=r"t.jsonl:2: not a JSON line"):
        journal_records(p)


def lockin_amplitude_g(samples, rate_hz, freq_hz):
    """The fundamental's amplitude by least squares on cos, sin and a constant over the whole
    block (what the daemon's guard does to each block, control::lockin::block_amplitude_g)."""
    t = np.arange(len(samples)) / rate_hz
    w = 2 * math.pi * freq_hz
    a = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    (c, s, _), *_ = np.linalg.lstsq(a, samples, rcond=None)
    return math.hypot(c, s)


def test_a_daemon_runs_journal_results_and_recording_read_back(daemon):
    c = Client(daemon.socket)
    small = SCAN.replace("[40, 80, 120]", "[40, 80]").replace("max_trials = 12", "max_trials = 6")
    queued = c.queue_item_add(small, protocol_path="readers.toml", seed=5)
    c.queue_start()
    entry = c.wait(queued.item.uid, timeout_s=120)
    assert entry.outcome is m.RunOutcome.COMPLETED, entry.reason

    # The results are the scan's JSON document (what scan.json holds).
    rows = read_scan_json(entry.results).to_dict("records")
    assert [r["freq_hz"] for r in rows] == [40, 80]
    j = read_trial_journal(entry.journal)
    assert len(j) == entry.trials == sum(r["a_l_trials"] + r["a_c_trials"] for r in rows)

    rec = read_recording(entry.recording)
    # /protocol/trials carries the journal's records, in the same order.
    trials = rec.messages["/protocol/trials"]
    assert [t["record"] for t in trials] == journal_records(entry.journal)
    # /control: one row per control update, numbered from 0 on each of the scan's rigs.
    ctl = rec.control
    n = len(ctl["update"])
    u = ctl["update"]
    assert n > 100 and u[0] == 0
    assert all(b == a + 1 or b == 0 for a, b in zip(u[:-1], u[1:]))
    assert all(len(v) == n for v in ctl.values())
    # /accel: every block (accel_every = 1), its samples exactly code × lsb.
    acc = rec.accel
    assert acc is not None and acc.codes is not None
    assert len(acc.block_t0_s) == n
    for k in range(n):
        lo = acc.block_start[k]
        block, codes = acc.block(k), acc.codes[lo:lo + len(acc.block(k))]
        assert np.array_equal(block, codes.astype(float) * acc.block_lsb_g[k]), k
    # Each block, demodulated here from its decoded samples, gives the Γ the daemon measured
    # on it: the decoding is the daemon's, sample for sample.
    checked = 0
    for k in range(0, n, 20):
        block = acc.block(k)
        if ctl["freq_hz"][k] <= 0 or len(block) == 0:
            continue
        amp = lockin_amplitude_g(block, acc.block_sample_rate_hz[k], ctl["freq_hz"][k])
        assert amp == pytest.approx(ctl["gamma_measured_g"][k], rel=1e-9, abs=1e-12), k
        checked += 1
    assert checked > 100
    df = rec.control_frame()
    assert len(df) == n and {"log_time_ns", "update", "gamma_measured_g"} <= set(df.columns)
