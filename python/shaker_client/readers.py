"""A run's files as tables and arrays: scan.json and scan.csv (``shaker scan --out DIR``), a
trial journal (``shaker scan --journal FILE``, the daemon's ``runs/<uid>.trials.jsonl``), and a
run's MCAP recording (``runs/*.mcap``).

pandas is imported only by the functions that return DataFrames, numpy and the official
``mcap`` reader (with ``mcap-protobuf-support`` for ``/accel``) only by :func:`read_recording`:
``pip install "./python[analysis]"`` brings them.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Union

PathLike = Union[str, os.PathLike]

#: The columns of scan.csv, in its order (one row per frequency).
SCAN_COLUMNS = [
    "freq_hz",
    "a_l_g", "a_l_lo_g", "a_l_hi_g", "a_l_trials",
    "a_c_g", "a_c_lo_g", "a_c_hi_g", "a_c_trials",
]


def _pandas():
    try:
        import pandas
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "this reader returns a pandas DataFrame: pip install pandas "
            '(or pip install "./python[analysis]")'
        ) from e
    return pandas


def load_scan(source: Union[PathLike, dict]) -> dict:
    """A scan document: scan.json's path, or the document itself (e.g. ``shaker scan --json``'s
    output, or a daemon history entry's ``results``)."""
    if isinstance(source, dict):
        doc = source
    else:
        with open(source) as f:
            doc = json.load(f)
    if "results" not in doc:
        raise ValueError(f"{source if not isinstance(source, dict) else 'document'}: "
                         "not a scan result (no `results`)")
    return doc


def scan_rows(source: Union[PathLike, dict]) -> List[Dict[str, Any]]:
    """One dict per frequency with scan.csv's columns plus the intervals' flags
    (``a_l_converged``, ``a_l_at_range_edge``, the same for a_c) and, when the simulator's
    ground truth was checked, ``a_l_truth_g`` / ``a_c_truth_g``."""
    doc = load_scan(source)
    rows = []
    for r in doc["results"]:
        row: Dict[str, Any] = {"freq_hz": r["freq_hz"]}
        for t in ("a_l", "a_c"):
            est = r[t]
            row[f"{t}_g"] = est["estimate"]
            row[f"{t}_lo_g"], row[f"{t}_hi_g"] = est["ci95"]
            row[f"{t}_trials"] = est["trials"]
        for t in ("a_l", "a_c"):
            row[f"{t}_converged"] = r[t]["converged"]
            row[f"{t}_at_range_edge"] = r[t]["at_range_edge"]
            truth = r.get(f"{t}_truth")
            row[f"{t}_truth_g"] = truth["truth_estimate"]["estimate"] if truth else None
        row["rig_time_s"] = r.get("rig_time_s")
        rows.append(row)
    return rows


def read_scan_json(source: Union[PathLike, dict]):
    """scan.json as a DataFrame, one row per frequency (scan.csv's columns first, at full
    precision); ``df.attrs`` holds the scan's ``name`` and ``f_t_hz``."""
    pd = _pandas()
    doc = load_scan(source)
    df = pd.DataFrame(scan_rows(doc))
    df.attrs["name"] = doc.get("name")
    df.attrs["f_t_hz"] = doc.get("f_t_hz")
    return df


def read_scan_csv(path: PathLike):
    """scan.csv as a DataFrame (its estimates are rounded to 5 decimals, as the file has them)."""
    pd = _pandas()
    df = pd.read_csv(path)
    missing = [c for c in SCAN_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: not a scan.csv (missing {', '.join(missing)})")
    return df


def scan_trials(source: Union[PathLike, dict]):
    """Every trial of a scan document's searches (its ``trial_log``s), one row each:
    ``freq_hz``, ``threshold`` (a_l, a_c), ``n`` (order within its search), and the trial's own
    fields (``accel_g``, ``positive``, ...)."""
    pd = _pandas()
    rows = []
    for r in load_scan(source)["results"]:
        for t in ("a_l", "a_c"):
            for n, trial in enumerate(r[t]["trial_log"]):
                rows.append({"freq_hz": r["freq_hz"], "threshold": t, "n": n, **trial})
    return pd.DataFrame(rows)


def journal_records(path: PathLike) -> List[dict]:
    """The trials of a trial journal, one JSON object a line, in order. A torn last line (a
    crash mid-write, no newline after it) is skipped, as the daemon does when it reads the
    journal; a bad line elsewhere is an error naming its line."""
    text = Path(path).read_text()
    lines = text.splitlines()
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except ValueError as e:
            if i + 1 == len(lines) and not text.endswith("\n"):
                break
            raise ValueError(f"{path}:{i + 1}: not a JSON line ({e})") from None
    return out


#: A trial record's `kind` as the threshold it measures.
KIND_THRESHOLD = {"a_l_trial": "a_l", "a_c_trial": "a_c", "up_ramp": "up-ramp",
                  "down_ramp": "down-ramp"}


def read_trial_journal(path: PathLike):
    """A trial journal as a DataFrame, one row per trial in the order they finished; a scan's
    records get a ``threshold`` column (a_l, a_c) beside their ``kind``."""
    pd = _pandas()
    recs = journal_records(path)
    df = pd.DataFrame(recs)
    if "kind" in df.columns:
        df.insert(df.columns.get_loc("kind") + 1, "threshold",
                  df["kind"].map(lambda k: KIND_THRESHOLD.get(k, k)))
    return df


# -- MCAP recordings -------------------------------------------------------------------------

@dataclass
class AccelBlocks:
    """The ``/accel`` channel: every raw accelerometer block, decoded from its ADC codes
    (``samples_g[i] = code[i] * lsb_g`` exactly) and joined, in the order they were recorded.
    ``t_s`` is each sample's time on the clock of the rig that took it (block start + i / rate;
    a scan's searches may run on rigs of their own, each with its clock)."""

    t_s: Any
    samples_g: Any
    codes: Any
    block_t0_s: Any
    block_sample_rate_hz: Any
    block_lsb_g: Any
    block_log_time_ns: Any
    #: Where each block's samples start in the joined arrays (its length: the next start).
    block_start: Any

    def block(self, k: int):
        """The samples of block ``k``, g."""
        end = self.block_start[k + 1] if k + 1 < len(self.block_start) else len(self.samples_g)
        return self.samples_g[self.block_start[k]:end]

    def __len__(self) -> int:
        return len(self.samples_g)


@dataclass
class Recording:
    """One MCAP file of a run. ``control`` maps each field of ``/control`` (``t_s``,
    ``gamma_target_g``, ``gamma_measured_g``, ``drive_volts``, ...) and ``log_time_ns`` to a
    numpy array; ``accel`` is the joined ``/accel`` blocks; ``messages`` the other JSON topics'
    messages (``/protocol/trials``, ``/safety``, ...) as dicts; ``metadata`` the file's."""

    path: str
    control: Dict[str, Any]
    accel: Optional[AccelBlocks]
    messages: Dict[str, List[dict]] = field(default_factory=dict)
    metadata: Dict[str, Dict[str, str]] = field(default_factory=dict)

    def control_frame(self):
        """``/control`` as a pandas DataFrame."""
        return _pandas().DataFrame(self.control)


def _decode_accel(decoded: Any, np: Any):
    """One ``shaker.AccelBlock`` (protobuf): its samples in g, and its int16 codes (None when
    the samples are off an int16 grid and sent as doubles)."""
    n = decoded.sample_count
    planes = decoded.codes_i16_planes
    if planes:
        if len(planes) != 2 * n:
            raise ValueError(f"/accel: {len(planes)} code bytes for {n} samples")
        b = np.frombuffer(planes, dtype=np.uint8)
        codes = (b[:n].astype(np.uint16) | (b[n:].astype(np.uint16) << 8)).view(np.int16)
        return codes.astype(np.float64) * decoded.lsb_g, codes
    return np.asarray(decoded.samples_g, dtype=np.float64), None


def read_recording(path: PathLike, topics: Optional[Iterable[str]] = None) -> Recording:
    """Reads a run's MCAP file with the official ``mcap`` reader: ``/control`` into arrays,
    ``/accel`` (protobuf ADC codes, decoded with ``mcap-protobuf-support`` from the schema in
    the file) into samples, the other JSON topics into dicts. ``topics`` limits what is read
    (``/camera/image`` frames are skipped unless asked for: they are large)."""
    import numpy as np
    from mcap.reader import make_reader

    want = None if topics is None else set(topics)
    control: Dict[str, list] = {}
    blocks: List[tuple] = []
    messages: Dict[str, List[dict]] = {}
    decoders: Dict[int, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        f.seek(0)
        reader = make_reader(f)
        chosen = (lambda t: t in want) if want is not None else (lambda t: t != "/camera/image")
        # In file order: the daemon writes log times in order (they never go back), and
        # sorting 10⁵ messages costs more than the reading.
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            if not chosen(topic):
                continue
            if channel.message_encoding == "protobuf":
                if channel.id not in decoders:
                    from mcap_protobuf.decoder import DecoderFactory

                    decoders[channel.id] = DecoderFactory().decoder_for("protobuf", schema)
                decoded = decoders[channel.id](message.data)
                if topic == "/accel":
                    samples, codes = _decode_accel(decoded, np)
                    blocks.append((message.log_time, decoded, samples, codes))
                continue
            doc = json.loads(message.data)
            if topic == "/control":
                control.setdefault("log_time_ns", []).append(message.log_time)
                for k, v in doc.items():
                    control.setdefault(k, []).append(v)
            else:
                messages.setdefault(topic, []).append(doc)
    arrays = {k: np.asarray(v) for k, v in control.items()}
    accel = None
    if blocks:
        t = [d.t0_s + np.arange(d.sample_count) / d.sample_rate_hz for _, d, _, _ in blocks]
        have_codes = all(c is not None for *_, c in blocks)
        accel = AccelBlocks(
            t_s=np.concatenate(t),
            samples_g=np.concatenate([s for _, _, s, _ in blocks]),
            codes=np.concatenate([c for *_, c in blocks]) if have_codes else None,
            block_t0_s=np.array([d.t0_s for _, d, _, _ in blocks]),
            block_sample_rate_hz=np.array([d.sample_rate_hz for _, d, _, _ in blocks]),
            block_lsb_g=np.array([d.lsb_g for _, d, _, _ in blocks]),
            block_log_time_ns=np.array([lt for lt, *_ in blocks], dtype=np.int64),
            block_start=np.cumsum([0] + [len(s) for _, _, s, _ in blocks[:-1]]),
        )
    return Recording(str(path), arrays, accel, messages, metadata)


__all__ = [
    "SCAN_COLUMNS", "load_scan", "scan_rows", "read_scan_json", "read_scan_csv", "scan_trials",
    "journal_records", "read_trial_journal", "AccelBlocks", "Recording", "read_recording",
]
