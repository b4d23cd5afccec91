#!/usr/bin/env python3
"""Reads a `controller sim|run --mcap FILE` recording with the Python `mcap` reader (an
implementation independent of the Rust writer) and checks it against the same run's
`--trace FILE.csv`: the channels, their JSON schemas, one /controller message per cycle, log
times t_k = t0 + k·T in order (t0: 0 in a sim, the controller's clock in a real-time run), every value equal to the trace's, the run's metadata and summary.json.

    check_mcap.py RUN.mcap TRACE.csv PERIOD_S [T0_NS]

T0_NS: the log time cycle 0 must have (0 for a sim); without it, taken from the first message.
"""
import csv
import json
import sys

from mcap.reader import make_reader

ARRAYS = ["q", "qd", "q_desired", "joint_error", "sync_error", "sliding", "forces", "pose_error"]
# The trace's column stem of each (forces are force1..force6 there).
COLUMN = {name: name for name in ARRAYS} | {"forces": "force"}


def fail(what):
    print(f"check_mcap: {what}", file=sys.stderr)
    sys.exit(1)


def main(mcap_path, trace_path, period_s, expected_t0_ns=None):
    with open(trace_path, newline="") as f:
        trace = list(csv.DictReader(f))
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section: the file was not finished")
        topics = {c.topic: c for c in summary.channels.values()}
        if set(topics) != {"/controller"}:
            fail(f"channels {sorted(topics)}, expected /controller")
        channel = topics["/controller"]
        schema = summary.schemas[channel.schema_id]
        if channel.message_encoding != "json" or schema.encoding != "jsonschema":
            fail(f"/controller: message encoding {channel.message_encoding}, schema encoding {schema.encoding}")
        properties = json.loads(schema.data)["properties"]
        missing = [k for k in ["cycle", "t_s"] + ARRAYS if k not in properties]
        if missing:
            fail(f"the schema lacks {missing}")
        messages = [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages(topics=["/controller"])]
        if len(messages) != len(trace):
            fail(f"{len(messages)} /controller messages, the trace has {len(trace)} cycles")
        previous = -1
        t0 = messages[0][0] - round(int(trace[0]["cycle"]) * period_s * 1e9) if messages else 0
        if expected_t0_ns is not None and t0 != expected_t0_ns:
            fail(f"cycle 0's log time is {t0} ns, expected {expected_t0_ns}")
        for (log_time, msg), row in zip(messages, trace):
            cycle = int(row["cycle"])
            if msg["cycle"] != cycle:
                fail(f"message of cycle {msg['cycle']} where the trace has cycle {cycle}")
            if log_time != t0 + round(cycle * period_s * 1e9) or log_time <= previous:
                fail(f"cycle {cycle}: log time {log_time} ns is not t_k in order")
            previous = log_time
            if msg["t_s"] != float(row["t_s"]):
                fail(f"cycle {cycle}: t_s {msg['t_s']} vs the trace's {row['t_s']}")
            for name in ARRAYS:
                for leg in range(6):
                    column = f"{COLUMN[name]}{leg + 1}"
                    if msg[name][leg] != float(row[column]):
                        fail(f"cycle {cycle}: {name}[{leg}] = {msg[name][leg]}, the trace's {column} is {row[column]}")
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        if "run" not in metadata or int(metadata["run"]["cycles"]) != len(trace):
            fail(f"metadata {metadata}")
        attachments = {a.name: a for a in reader.iter_attachments()}
        if "summary.json" not in attachments:
            fail(f"attachments {sorted(attachments)}")
        run = json.loads(attachments["summary.json"].data)
        if run["law"] != metadata["run"]["law"]:
            fail(f"summary.json law {run['law']} vs metadata {metadata['run']['law']}")
    print(f"check_mcap: {mcap_path}: /controller {len(messages)} messages equal to the trace's {len(trace)} rows; "
          f"metadata and summary.json of {run['law']} ({run['cycles']} cycles)")


if __name__ == "__main__":
    if len(sys.argv) not in (4, 5):
        fail("usage: check_mcap.py RUN.mcap TRACE.csv PERIOD_S [T0_NS]")
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4]) if len(sys.argv) == 5 else None)
