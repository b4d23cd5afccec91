#!/usr/bin/env python3
"""Decodes a pcap capture of ours with Wireshark's CANopen dissector (tshark, an implementation
independent of ours) and checks it against the run's own record of the same frames:

    check_pcap.py CAPTURE.pcap --log BUS.log     # candump log (hil-bridge dump --log, controller sim --bus-log)
    check_pcap.py CAPTURE.pcap --mcap RUN.mcap   # the run's /can topic (controller run --mcap)

Checked: the file is a nanosecond pcap of SocketCAN frames; every frame decodes as CANopen (no
malformed frame); the time stamps are in order; frame by frame, the identifier and the CANopen
function tshark names are the record's, at the record's instant (a log's microseconds; an MCAP's
log time, on another clock: a constant offset); and the counts of SYNC, PDO, SDO, NMT, heartbeat
and EMCY frames are printed and equal.
"""
import collections
import json
import subprocess
import sys

TSHARK = ["tshark", "-d", "can.subdissector,canopen", "--disable-heuristic", "autosar_nm_can_heur"]

# CiA 301's function codes (COB-ID bits 7-10) as tshark's canopen.function_code reports them.
FUNCTIONS = {0x0: "NMT", 0x1: "SYNC/EMCY", 0x3: "TPDO1", 0x4: "RPDO1", 0x5: "TPDO2", 0x6: "RPDO2",
             0x7: "TPDO3", 0x8: "RPDO3", 0x9: "TPDO4", 0xA: "RPDO4", 0xB: "SDO response",
             0xC: "SDO request", 0xE: "heartbeat"}


def fail(what):
    print(f"check_pcap: {what}", file=sys.stderr)
    sys.exit(1)


def function_of_id(can_id):
    """The function by the predefined connection set, from the identifier alone."""
    code, node = can_id >> 7, can_id & 0x7F
    if code == 0x1:
        return "SYNC" if node == 0 else "EMCY"
    return FUNCTIONS.get(code, f"code {code:#x}")


def tshark_frames(path):
    info = subprocess.run(["capinfos", "-t", "-a", "-e", "-M", path], capture_output=True, text=True, check=True).stdout
    header = subprocess.run(["capinfos", path], capture_output=True, text=True, check=True).stdout
    if "nanosecond pcap" not in header or "SocketCAN" not in header:
        fail(f"{path}: not a nanosecond pcap of SocketCAN frames:\n{info}{header}")
    malformed = subprocess.run(TSHARK + ["-r", path, "-Y", "_ws.malformed || _ws.expert.severity >= warning"], capture_output=True, text=True, check=True).stdout
    if malformed.strip():
        fail(f"{path}: tshark finds malformed frames:\n{malformed[:2000]}")
    fields = ["frame.time_epoch", "can.id", "can.flags.xtd", "canopen.function_code", "canopen.node_id"]
    out = subprocess.run(TSHARK + ["-r", path, "-T", "fields", "-E", "separator=,"] + sum((["-e", f] for f in fields), []),
                         capture_output=True, text=True, check=True).stdout
    frames = []
    for line in out.splitlines():
        stamp, can_id, extended, code, node = line.split(",")
        seconds, _, fraction = stamp.partition(".")
        if len(fraction) != 9:
            fail(f"time stamp {stamp}: not nanoseconds")
        if not code:
            fail(f"frame {can_id} at {stamp}: tshark did not decode it as CANopen")
        code, node = int(code, 16), int(node, 16)
        name = FUNCTIONS.get(code, f"code {code:#x}")
        if code == 0x1:
            name = "SYNC" if node == 0 else "EMCY"
        frames.append((int(seconds) * 10**9 + int(fraction), int(can_id), name))
    return frames


def log_frames(path):
    frames = []
    for line in open(path):
        stamp, _channel, frame = line.split()
        can_id = int(frame.split("#")[0], 16)
        seconds, _, fraction = stamp.strip("()").partition(".")
        frames.append((int(seconds) * 10**9 + int(fraction.ljust(9, "0")), can_id, function_of_id(can_id)))
    return frames, 1000  # the log's time stamps are microseconds


def mcap_frames(path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        # hexapod.CanFrames: a bus cycle's frames a message, each at its offset from the message's time.
        frames = [(m.log_time + offset, can_id) for _, _, m, batch in reader.iter_decoded_messages(topics=["/can"]) for offset, can_id in zip(batch.offset_ns, batch.id)]
    return [(t, i, function_of_id(i)) for t, i in frames], None


def main(pcap, kind, record):
    captured = tshark_frames(pcap)
    recorded, resolution_ns = log_frames(record) if kind == "--log" else mcap_frames(record)
    if len(captured) != len(recorded):
        fail(f"{len(captured)} frames in {pcap}, {len(recorded)} in {record}")
    if any(b[0] < a[0] for a, b in zip(captured, captured[1:])):
        fail("the capture's time stamps are not in order")
    offset = captured[0][0] - recorded[0][0] if resolution_ns is None and captured else 0
    for n, ((t, can_id, name), (t_rec, id_rec, name_rec)) in enumerate(zip(captured, recorded)):
        if can_id != id_rec or name != name_rec:
            fail(f"frame {n}: tshark reads {can_id:#x} {name}, the record has {id_rec:#x} {name_rec}")
        # A log rounds to microseconds; an MCAP's clock differs from the capture's by a constant.
        if abs(t - t_rec - offset) > (resolution_ns or 1):
            fail(f"frame {n} ({can_id:#x}): captured at {t} ns, recorded at {t_rec} ns (offset {offset})")
    counts = collections.Counter(name for _, _, name in captured)
    if counts != collections.Counter(name for _, _, name in recorded):
        fail(f"counts differ: {counts} vs the record's")
    listed = ", ".join(f"{name} {counts[name]}" for name in sorted(counts))
    print(f"check_pcap: {pcap}: {len(captured)} frames decoded as CANopen by tshark, ns time stamps in order, "
          f"equal to {record} frame by frame: {listed}")


if __name__ == "__main__":
    if len(sys.argv) != 4 or sys.argv[2] not in ("--log", "--mcap"):
        fail("usage: check_pcap.py CAPTURE.pcap --log BUS.log | --mcap RUN.mcap")
    main(sys.argv[1], sys.argv[2], sys.argv[3])
