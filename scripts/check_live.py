#!/usr/bin/env python3
"""Checks what a live viewer (scripts/foxglove_client.js, Foxglove's TypeScript client) decoded
from a `--live` server during a run against the run's own `--trace FILE.csv`:

- /controller: at least --min-share (0.95) of the trace's cycles arrived; every message with a
  state equals the trace's row of its cycle, value for value; no cycle twice;
- with --served N --lost K (what the controller said its live view received and lost before the
  server): the viewer got exactly the N samples the server had (nothing dropped between the server
  and a viewer that keeps up), and the cycles it misses are the K the server counted;
- /platform: the base, the platform and six legs (12 points) in each message;
- with --bus (the viewer subscribed to /can and /log of a run on the bus): every SYNC of the
  cyclic phase on /can (at least one per trace row), and /log told each drive's boot-up and
  "Operation enabled" as they happened.

    check_live.py CLIENT.jsonl TRACE.csv [--min-share 0.95] [--served N --lost K] [--bus]
"""
import csv
import json
import sys

# The trace's columns and the comparison of a message with its row: check_mcap.py's.
from check_mcap import check_row


def fail(what):
    print(f"check_live: {what}", file=sys.stderr)
    sys.exit(1)


def main(client_path, trace_path, min_share, served, lost, bus):
    with open(trace_path, newline="") as f:
        trace = {int(row["cycle"]): row for row in csv.DictReader(f)}
    by_topic = {"/controller": [], "/platform": [], "/can": [], "/log": []}
    for line in open(client_path):
        entry = json.loads(line)
        by_topic[entry["topic"]].append(entry["message"])
    controller, platform = by_topic["/controller"], by_topic["/platform"]
    cycles = [m.get("cycle", 0) for m in controller]
    if len(set(cycles)) != len(cycles):
        fail("a cycle arrived twice")
    compared = 0
    for m in controller:
        if not m["q"]:
            continue  # a period a stall took: no state (the trace has no row for it)
        row = trace.get(m.get("cycle", 0))
        if row is None:
            fail(f"cycle {m.get('cycle', 0)} arrived with a state the trace does not have")
        check_row(m.get("cycle", 0), m, row, "check_live")
        compared += 1
    arrived = set(cycles) & set(trace)
    share = len(arrived) / len(trace) if trace else 0.0
    if share < min_share:
        fail(f"{len(arrived)} of the trace's {len(trace)} cycles arrived ({share:.1%}), fewer than {min_share:.0%}")
    if served is not None:
        if len(controller) != served:
            fail(f"the viewer decoded {len(controller)} /controller messages, the server had {served}")
        missing = (max(cycles) - min(cycles) + 1 - len(cycles)) if cycles else 0
        if missing != lost:
            fail(f"the viewer misses {missing} cycles, the server counted {lost} lost")
    for update in platform:
        entities = {e["id"]: e for e in update["entities"]}
        if sorted(entities) != ["base", "legs", "platform"] or len(entities["legs"]["lines"][0]["points"]) != 12:
            fail(f"/platform: entities {sorted(entities)}")
    if not platform:
        fail("no /platform message arrived")
    bus_words = ""
    if bus:
        functions = [f for batch in by_topic["/can"] for f in batch["function"]]
        syncs = functions.count("SYNC")
        if syncs < len(trace):
            fail(f"/can: {syncs} SYNCs for the trace's {len(trace)} cycles")
        log = [m["message"] for m in by_topic["/log"]]
        for text in [f"node {n}: boot-up" for n in range(1, 7)] + [f"node {n}: CiA 402 Operation enabled" for n in range(1, 7)]:
            if text not in log:
                fail(f"/log lacks {text!r}: {log[:20]}")
        bus_words = f"; /can {len(functions)} frames ({syncs} SYNCs), /log {len(log)} lines with the six boot-ups and 'Operation enabled'"
    print(f"check_live: {client_path}: /controller {len(controller)} messages, {len(arrived)} of the trace's {len(trace)} cycles ({share:.1%}), "
          f"{compared} equal to their trace rows{'' if served is None else f', all {served} the server had (it lost {lost} before it)'}; /platform {len(platform)} with the rig in 3D{bus_words}")


if __name__ == "__main__":
    args = sys.argv[1:]
    options = {"--min-share": "0.95", "--served": None, "--lost": "0"}
    bus = "--bus" in args
    args = [a for a in args if a != "--bus"]
    while len(args) > 2 and args[-2] in options:
        options[args[-2]] = args[-1]
        args = args[:-2]
    if len(args) != 2:
        fail("usage: check_live.py CLIENT.jsonl TRACE.csv [--min-share 0.95] [--served N --lost K]")
    served = int(options["--served"]) if options["--served"] is not None else None
    main(args[0], args[1], float(options["--min-share"]), served, int(options["--lost"]), bus)
