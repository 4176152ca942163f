#!/usr/bin/env python3
"""Opens shaker recordings with the official Python `mcap` reader and checks every message.

Usage: check_mcap.py --foxglove-schemas SCHEMAS.json [--expect TOPIC ...] FILE [FILE ...]

Each FILE must open with `mcap.reader.make_reader` and have a summary (a torn or unrepaired file
fails here). Every JSON message is validated (python `jsonschema`) against its channel's schema;
for `foxglove.*` schemas that schema must equal Foxglove's published one (from the npm package
@foxglove/schemas, dumped by foxglove_schemas.js), and Foxglove timestamps must equal the log time.
Protobuf messages are decoded with `mcap-protobuf-support` from the schema in the file. Log times
must never go back, within a file and from one FILE to the next (attempts of one run, in order).
Prints one JSON object per file with message counts per topic; exits 1 on the first failure.
"""
import argparse
import json
import sys

import jsonschema
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def fail(msg):
    print(f"check_mcap: {msg}", file=sys.stderr)
    sys.exit(1)


def stamps(value, path=""):
    """Foxglove `time` objects ({sec, nsec} under a key named timestamp) inside a message."""
    if isinstance(value, dict):
        for k, v in value.items():
            if k == "timestamp" and isinstance(v, dict) and set(v) == {"sec", "nsec"}:
                yield path + k, v["sec"] * 1_000_000_000 + v["nsec"]
            else:
                yield from stamps(v, path + k + ".")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from stamps(v, f"{path}{i}.")


def check(path, foxglove, last_log_time):
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        protobuf = DecoderFactory()
        decoders = {}
        summary = reader.get_summary()
        if summary is None:
            fail(f"{path}: no summary")
        validators = {}
        for sid, schema in summary.schemas.items():
            if schema.encoding != "jsonschema":
                continue
            doc = json.loads(schema.data)
            if schema.name.startswith("foxglove."):
                official = foxglove.get(schema.name)
                if official is None:
                    fail(f"{path}: {schema.name} is not one of Foxglove's schemas")
                if doc != official:
                    fail(f"{path}: schema {schema.name} differs from Foxglove's published one")
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            validators[sid] = cls(doc)
        first = None
        n = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            n += 1
            where = f"{path}: {channel.topic} message {message.sequence}"
            if message.log_time < last_log_time:
                fail(f"{where}: log time {message.log_time} goes back (after {last_log_time})")
            last_log_time = message.log_time
            first = message.log_time if first is None else first
            if channel.message_encoding == "json":
                doc = json.loads(message.data)
                errors = sorted(validators[schema.id].iter_errors(doc), key=str)
                if errors:
                    fail(f"{where} ({schema.name}): {errors[0].message} at {list(errors[0].path)}")
                if schema.name.startswith("foxglove."):
                    for k, ns in stamps(doc):
                        if ns != message.log_time:
                            fail(f"{where}: {k} {ns} is not the log time {message.log_time}")
            elif channel.message_encoding == "protobuf":
                if channel.id not in decoders:
                    decoders[channel.id] = protobuf.decoder_for("protobuf", schema)
                decoded = decoders[channel.id](message.data)
                if schema.name == "shaker.AccelBlock":
                    codes = len(decoded.codes_i16_planes)
                    held = codes // 2 if codes else len(decoded.samples_g)
                    if held != decoded.sample_count or decoded.sample_count == 0:
                        fail(f"{where}: {held} samples held, {decoded.sample_count} declared")
            else:
                fail(f"{where}: unexpected encoding {channel.message_encoding}")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        stats = summary.statistics
        if stats is None or stats.message_count != n:
            fail(f"{path}: {n} messages read, summary says {stats and stats.message_count}")
        meta = {}
        for idx in summary.metadata_indexes:
            meta[idx.name] = True
    return {"file": path, "messages": n, "topics": counts, "first_log_time": first,
            "last_log_time": last_log_time, "metadata": sorted(meta)}, last_log_time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--foxglove-schemas", required=True)
    ap.add_argument("--expect", action="append", default=[], help="a topic that must have messages")
    ap.add_argument("files", nargs="+")
    a = ap.parse_args()
    with open(a.foxglove_schemas) as f:
        foxglove = json.load(f)["schemas"]
    last = 0
    for p in a.files:
        report, last = check(p, foxglove, last)
        for t in a.expect:
            if not report["topics"].get(t):
                fail(f"{p}: no messages on {t}")
        print(json.dumps(report))


if __name__ == "__main__":
    main()
