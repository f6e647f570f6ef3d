#!/usr/bin/env python3
"""Reads a run's run.mcap with the Python `mcap` package (an MCAP implementation independent of
the Rust writer) and checks it: the channel list, the message count of every channel, contiguous
sequence numbers from 1, and that every message is JSON carrying its schema's required fields
with their types.

Expected counts come either from `--expect FILE.json` ({"channels": {topic: count}}) or from the
run folder's own files (`--run-dir DIR`: one /axis/<name>/state message per non-empty cell group
of trace.csv, one /events message per events.jsonl line).

Prints one JSON line of what it read; exits 0 if every check holds, 1 with the failures, and 3
(after printing "SKIPPED: ...") when the `mcap` package is not installed.
"""

import argparse
import csv
import json
import sys

try:
    from mcap.reader import make_reader
except ImportError as e:  # the caller reports the check as skipped, never as passed
    print(f"SKIPPED: the Python mcap package is missing ({e}); pip install mcap")
    sys.exit(3)

JSON_TYPES = {
    "number": (int, float),
    "integer": (int,),
    "boolean": (bool,),
    "string": (str,),
    "object": (dict,),
    "null": (type(None),),
}


def type_ok(value, schema):
    """Whether `value` has one of the types `schema` allows (bool is no number in JSON)."""
    allowed = schema.get("type")
    if allowed is None:
        return True
    if isinstance(allowed, str):
        allowed = [allowed]
    for t in allowed:
        if t in ("number", "integer") and isinstance(value, bool):
            continue
        if isinstance(value, JSON_TYPES[t]):
            if t == "integer" and "minimum" in schema and value < schema["minimum"]:
                return False
            return True
    return False


def expected_from_run_dir(run_dir):
    """Per-channel counts that trace.csv and events.jsonl imply."""
    counts = {}
    with open(f"{run_dir}/trace.csv", newline="") as f:
        rows = csv.reader(f)
        header = next(rows)
        # The first axis's columns are unprefixed; every other's are `<name>.<column>`.
        names = ["?"]
        for h in header:
            prefix = h.split(".")[0]
            if "." in h and prefix not in names:
                names.append(prefix)
        x1 = {0: header.index("x1")}
        for i, n in enumerate(names[1:], start=1):
            x1[i] = header.index(f"{n}.x1")
        per_axis = {i: 0 for i in x1}
        for row in rows:
            for i, col in x1.items():
                if col < len(row) and row[col] != "":
                    per_axis[i] += 1
    with open(f"{run_dir}/events.jsonl") as f:
        events = sum(1 for line in f if line.strip())
    return per_axis, names, events


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mcap")
    p.add_argument("--expect")
    p.add_argument("--run-dir")
    args = p.parse_args()

    failures = []
    with open(args.mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            failures.append("no summary section (file not finished)")
            channels = {}
            schemas = {}
        else:
            channels = {c.id: c for c in summary.channels.values()}
            schemas = {s.id: json.loads(s.data) for s in summary.schemas.values()}
            for c in channels.values():
                s = summary.schemas.get(c.schema_id)
                if c.message_encoding != "json" or s is None or s.encoding != "jsonschema":
                    failures.append(f"{c.topic}: encoding {c.message_encoding}, schema {s}")
        counts, next_seq = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            want = next_seq.get(topic, 1)
            if message.sequence != want and len(failures) < 50:
                failures.append(f"{topic}: sequence {message.sequence}, expected {want}")
            next_seq[topic] = message.sequence + 1
            if message.log_time != message.publish_time and len(failures) < 50:
                failures.append(f"{topic}: log_time != publish_time")
            body = json.loads(message.data)
            js = json.loads(schema.data)
            for field in js.get("required", []):
                if field not in body:
                    failures.append(f"{topic}: message {message.sequence} lacks {field}")
                elif not type_ok(body[field], js["properties"][field]) and len(failures) < 50:
                    failures.append(f"{topic}: {field} = {body[field]!r} is not {js['properties'][field]}")
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}

    topics = sorted(c.topic for c in channels.values())
    for name in ("run", "budget", "time"):
        if name not in metadata:
            failures.append(f"metadata record {name} missing")
    if "time" in metadata:
        for key in ("monotonic_epoch_ns", "wall_epoch_ns"):
            if key not in metadata["time"]:
                failures.append(f"time metadata lacks {key}")

    expected = {}
    if args.expect:
        with open(args.expect) as f:
            expected = json.load(f)["channels"]
        if sorted(expected) != topics:
            failures.append(f"channels {topics}, expected {sorted(expected)}")
    if args.run_dir:
        per_axis, names, events = expected_from_run_dir(args.run_dir)
        axis_names = metadata.get("run", {}).get("axes", "").split(",")
        for i, n in enumerate(axis_names):
            expected[f"/axis/{n}/state"] = per_axis.get(i, 0)
        expected["/events"] = events
        for n in axis_names:
            for kind in ("state", "drive"):
                if f"/axis/{n}/{kind}" not in topics:
                    failures.append(f"channel /axis/{n}/{kind} missing")
        for fixed in ["/events", "/moves"] + [
            f"/latency/controller/{m}"
            for m in ("wake_latency_ns", "compute_ns", "sensor_age_ns", "e2e_ns",
                      "held_cmd_age_ns", "loop_latency_ns")
        ]:
            if fixed not in topics:
                failures.append(f"channel {fixed} missing")
    for topic, n in expected.items():
        if counts.get(topic, 0) != n:
            failures.append(f"{topic}: {counts.get(topic, 0)} messages, expected {n}")

    print(json.dumps({"channels": topics, "counts": counts, "metadata": sorted(metadata),
                      "failures": failures}))
    if failures:
        for line in failures:
            print("FAIL:", line, file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
