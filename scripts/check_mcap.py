#!/usr/bin/env python3
"""Reads a `controller sim|run --mcap FILE` recording with the Python `mcap` reader (an
implementation independent of the Rust writer) and checks it against the same run's
`--trace FILE.csv` (and `--bus-log FILE`):

- the five channels and their protobuf schemas, decoded by the schemas inside the file
  (mcap-protobuf-support, Google's protobuf runtime): /controller (hexapod.ControllerCycle), /plant
  (hexapod.PlantTruth), /can (hexapod.CanFrame), /log (foxglove.Log), /platform
  (foxglove.SceneUpdate); the chunks compressed;
- /controller: one message per cycle, log times t_k = t0 + k·T in order (t0: 0 in a plain sim, the
  modelled bus's clock at cycle 0, the controller's clock in a real-time run), t_s = k·T, every
  value equal to the trace's (latched_s is the trace's t_s);
- /plant (when the run has the plant's truth): the true strokes within a micrometre of the measured
  ones at the same t_k (a sim latches its feedback at t_k, quantised to the PDO's resolution); with
  actuators (motor_q given) the motor-side strokes instead, which the drives' encoders count, and
  each t_k's delivered forces equal to the trace's delivered1..6 of the period before;
- /platform: every tenth cycle, the base, the platform and six legs; each leg's drawn length
  changes as its measured stroke does (the geometry follows the measurement);
- /can: a bus cycle's frames per message, one frame per frame of the bus log, same identifiers, in
  order; /log: the run's end in
  words, and with a bus the six drives' boot-up and "Operation enabled";
- the run's metadata and summary.json.

- with --layout FILE (a Foxglove layout, assets/foxglove-layout.json): every topic its panels show
  is in the file, and every plotted field is in that topic's messages.

    check_mcap.py RUN.mcap TRACE.csv PERIOD_S [--t0 NS] [--bus-log BUS.log] [--layout FILE]
"""
import collections
import csv
import json
import math
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

ARRAYS = ["q", "qd", "q_desired", "joint_error", "sync_error", "sliding", "forces", "pose_error"]
# The trace's column stem of each (forces are force1..force6 there).
COLUMN = {name: name for name in ARRAYS} | {"forces": "force"}


def fail(what, who="check_mcap"):
    print(f"{who}: {what}", file=sys.stderr)
    sys.exit(1)


def check_row(cycle, msg, row, who="check_mcap"):
    """A /controller message's arrays equal, value for value, to its cycle's row of the trace."""
    for name in ARRAYS:
        for leg in range(6):
            column = f"{COLUMN[name]}{leg + 1}"
            if msg[name][leg] != float(row[column]):
                fail(f"cycle {cycle}: {name}[{leg}] = {msg[name][leg]}, the trace's {column} is {row[column]}", who)


def check_schema(summary, topics, topic, name, required):
    channel = topics[topic]
    schema = summary.schemas[channel.schema_id]
    if channel.message_encoding != "protobuf" or schema.encoding != "protobuf" or schema.name != name:
        fail(f"{topic}: message encoding {channel.message_encoding}, schema {schema.name} ({schema.encoding}), expected protobuf / {name}")
    return required


def to_dict(message):
    """A decoded protobuf message as plain values: repeated fields as lists, an unset field with
    presence (proto3 optional, a message) as None."""
    out = {}
    for field in message.DESCRIPTOR.fields:
        value = getattr(message, field.name)
        is_message = field.type == field.TYPE_MESSAGE
        if field.is_repeated:
            out[field.name] = [to_dict(v) for v in value] if is_message else list(value)
        elif field.has_presence and not message.HasField(field.name):
            out[field.name] = None
        else:
            out[field.name] = to_dict(value) if is_message else value
    return out


def check_fields(topic, message, required):
    missing = [k for k in required if k not in message.DESCRIPTOR.fields_by_name]
    if missing:
        fail(f"{topic}: the schema lacks {missing}")


def check_layout(layout_path, by_topic):
    import re
    layout = json.load(open(layout_path))
    shown = []
    for panel, config in layout["configById"].items():
        for path in config.get("paths", []):
            m = re.fullmatch(r"(/[a-z_/]+)\.([a-z_]+)(\[\d+\])?", path["value"])
            if not m:
                fail(f"{layout_path}: {panel}: path {path['value']!r} is not /topic.field[i]")
            topic, field = m.group(1), m.group(2)
            if not by_topic.get(topic) or field not in by_topic[topic][0][1]:
                fail(f"{layout_path}: {panel} plots {path['value']}: no such field in the file's {topic}")
            shown.append(path["value"])
        for topic in list(config.get("topics", {})) + ([config["topicToRender"]] if "topicToRender" in config else []):
            if topic not in by_topic:
                fail(f"{layout_path}: {panel} shows {topic}, which the file does not have")
            shown.append(topic)
    return shown


def main(mcap_path, trace_path, period_s, expected_t0_ns, bus_log, layout=None):
    with open(trace_path, newline="") as f:
        trace = list(csv.DictReader(f))
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section: the file was not finished")
        topics = {c.topic: c for c in summary.channels.values()}
        # A channel is in the file once it has a message: /can with a bus, /plant with the plant's truth.
        known = {"/controller", "/plant", "/can", "/log", "/platform"}
        needed = {"/controller", "/log", "/platform"} | ({"/can"} if bus_log is not None else set())
        if not needed <= set(topics) <= known:
            fail(f"channels {sorted(topics)}, expected {sorted(needed)} and at most {sorted(known)}")
        expected = set(topics)
        schemas = {
            "/controller": ("hexapod.ControllerCycle", ["cycle", "t_s", "latched_s", "flags"] + ARRAYS),
            "/plant": ("hexapod.PlantTruth", ["sync", "t_s", "pose", "rates", "q", "applied_forces", "delivered_forces", "motor_q"]),
            "/can": ("hexapod.CanFrames", ["offset_ns", "id", "flags", "data", "function", "node"]),
            "/log": ("foxglove.Log", ["timestamp", "level", "message", "name", "file", "line"]),
            "/platform": ("foxglove.SceneUpdate", ["deletions", "entities"]),
        }
        required = {t: check_schema(summary, topics, t, *schemas[t]) for t in expected}
        compressions = {c.compression for c in summary.chunk_indexes}
        if compressions != {"zstd"}:
            fail(f"chunks compressed {sorted(compressions)}, expected zstd")
        by_topic = {t: [] for t in expected}
        for _, channel, m, decoded in reader.iter_decoded_messages(log_time_order=True):
            if required[channel.topic] is not None:
                check_fields(channel.topic, decoded, required[channel.topic])
                required[channel.topic] = None
            by_topic[channel.topic].append((m.log_time, to_dict(decoded)))
        messages = by_topic["/controller"]
        if len(messages) != len(trace):
            fail(f"{len(messages)} /controller messages, the trace has {len(trace)} cycles")
        previous = -1
        t0 = messages[0][0] - round(int(trace[0]["cycle"]) * period_s * 1e9) if messages else 0
        if expected_t0_ns is not None and t0 != expected_t0_ns:
            fail(f"cycle 0's log time is {t0} ns, expected {expected_t0_ns}")
        measured = {}
        delivered = {}
        for (log_time, msg), row in zip(messages, trace):
            if "delivered1" in row:
                delivered[log_time + round(period_s * 1e9)] = [float(row[f"delivered{leg}"]) for leg in range(1, 7)]
            cycle = int(row["cycle"])
            if msg["cycle"] != cycle:
                fail(f"message of cycle {msg['cycle']} where the trace has cycle {cycle}")
            if log_time != t0 + round(cycle * period_s * 1e9) or log_time <= previous:
                fail(f"cycle {cycle}: log time {log_time} ns is not t_k in order")
            previous = log_time
            if abs(msg["t_s"] - cycle * period_s) > 1e-12 or msg["latched_s"] != float(row["t_s"]):
                fail(f"cycle {cycle}: t_s {msg['t_s']}, latched_s {msg['latched_s']} vs k·T and the trace's t_s {row['t_s']}")
            check_row(cycle, msg, row)
            measured[log_time] = msg["q"]
        plant = by_topic.get("/plant", [])
        compared = 0
        delivered_compared = 0
        for log_time, truth in plant:
            # Empty arrays: not there (no actuators; a pose the kinematics could not place).
            sensed = truth["motor_q"] or truth["q"]
            if log_time in measured and sensed and int(trace[0]["cycle"]) == 0 and t0 == 0:
                worst = max(abs(a - b) for a, b in zip(sensed, measured[log_time]))
                if worst > 1e-6:
                    fail(f"/plant at {log_time} ns: true {'motor-side ' if truth['motor_q'] else ''}strokes {sensed} vs measured {measured[log_time]} ({worst * 1e6:.2f} µm apart)")
                compared += 1
            if log_time in delivered:
                if not truth["motor_q"] or truth["delivered_forces"] != delivered[log_time]:
                    fail(f"/plant at {log_time} ns: delivered forces {truth['delivered_forces']} (motor_q {truth['motor_q']}), the trace's of the period before {delivered[log_time]}")
                delivered_compared += 1
        if delivered and delivered_compared < len(delivered) - 1:
            fail(f"/plant: {delivered_compared} messages compared with the trace's {len(delivered)} delivered rows")
        platform = by_topic["/platform"]
        if len(platform) != (len(messages) + 9) // 10:
            fail(f"{len(platform)} /platform messages for {len(messages)} cycles, expected one every tenth")
        first_lengths, first_q = None, None
        for log_time, update in platform:
            entities = {e["id"]: e for e in update["entities"]}
            if sorted(entities) != ["base", "legs", "platform"] or entities["base"]["frame_id"] != "base":
                fail(f"/platform at {log_time}: entities {sorted(entities)}")
            points = entities["legs"]["lines"][0]["points"]
            if len(points) != 12 or len(entities["platform"]["lines"][0]["points"]) != 6:
                fail(f"/platform at {log_time}: {len(points)} leg points")
            lengths = [math.dist([points[2 * i][c] for c in "xyz"], [points[2 * i + 1][c] for c in "xyz"]) for i in range(6)]
            q = measured[log_time]
            if first_lengths is None:
                first_lengths, first_q = lengths, q
            drift = max(abs((l - l0) - (s - s0)) for l, l0, s, s0 in zip(lengths, first_lengths, q, first_q))
            if drift > 1e-6:
                fail(f"/platform at {log_time}: leg lengths moved {drift * 1e6:.2f} µm off the measured strokes")
        # /can: a bus cycle's frames a message; one (instant, frame) per frame.
        can = [(t + batch["offset_ns"][i], {k: batch[k][i] for k in ("id", "data", "function", "node")}) for t, batch in by_topic.get("/can", []) for i in range(len(batch["id"]))]
        if [t for t, _ in can] != sorted(t for t, _ in can):
            fail("/can: frames not in time order")
        if bus_log is not None:
            logged = [int(line.split()[2].split("#")[0], 16) for line in open(bus_log)]
            if [m["id"] for _, m in can] != logged:
                fail(f"/can: {len(can)} frames, the bus log {len(logged)}, or not the same identifiers in order")
            functions = collections.Counter(m["function"] for _, m in can)
            undecoded = [f"{m['id']:#x}#{m['data'].hex()}" for _, m in can if m["function"] == "undecoded" and m["id"] != 0x77F]
            if undecoded:
                fail(f"/can: undecoded frames other than the controller's heartbeat: {undecoded[:5]}")
        log = [m["message"] for _, m in by_topic["/log"]]
        if not log or not (log[-1].startswith("completed ") or "ended early" in log[-1]):
            fail(f"/log does not end with the run's end: {log[-3:]}")
        if bus_log is not None:
            for text in [f"node {n}: boot-up" for n in range(1, 7)] + [f"node {n}: CiA 402 Operation enabled" for n in range(1, 7)]:
                if text not in log:
                    fail(f"/log lacks {text!r}: {log[:20]}")
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        if "run" not in metadata or int(metadata["run"]["cycles"]) != len(trace):
            fail(f"metadata {metadata}")
        attachments = {a.name: a for a in reader.iter_attachments()}
        if "summary.json" not in attachments:
            fail(f"attachments {sorted(attachments)}")
        run = json.loads(attachments["summary.json"].data)
        if run["law"] != metadata["run"]["law"]:
            fail(f"summary.json law {run['law']} vs metadata {metadata['run']['law']}")
    if layout is not None:
        shown = check_layout(layout, by_topic)
        print(f"check_mcap: {layout}: its {len(shown)} topics and plotted fields are in {mcap_path}")
    can_words = f"/can {len(can)} frames" + (f" = the bus log's ({', '.join(f'{k} {v}' for k, v in sorted(functions.items()))})" if bus_log else "")
    print(f"check_mcap: {mcap_path}: /controller {len(messages)} messages equal to the trace's {len(trace)} rows; "
          f"/plant {len(plant)} ({compared} within 1 µm of the measured strokes{f', {delivered_compared} with the delivered forces of the trace' if delivered else ''}); /platform {len(platform)} following the strokes; "
          f"{can_words}; /log {len(log)} lines; metadata and summary.json of {run['law']} ({run['cycles']} cycles)")


if __name__ == "__main__":
    args = sys.argv[1:]
    options = {}
    while len(args) > 3 and args[-2] in ("--t0", "--bus-log", "--layout"):
        options[args[-2]] = args[-1]
        args = args[:-2]
    if len(args) != 3:
        fail("usage: check_mcap.py RUN.mcap TRACE.csv PERIOD_S [--t0 NS] [--bus-log BUS.log] [--layout FILE]")
    main(args[0], args[1], float(args[2]), int(options["--t0"]) if "--t0" in options else None, options.get("--bus-log"), options.get("--layout"))
