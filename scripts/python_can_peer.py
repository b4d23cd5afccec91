#!/usr/bin/env python3
"""A real python-can peer on the udp_multicast bus, for tests/python_can.rs.

It announces itself with 123#DEADBEEF (and an FD frame 124##1 00..0B) until the Rust side
answers; for every frame it then receives with id 0x321 or extended 0x1ABCDEF0 it replies with
id + 1 and the data reversed. It exits after two replies or after the timeout.
"""
import sys
import time

import can

channel = sys.argv[1] if len(sys.argv) > 1 else "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"
port = int(sys.argv[2]) if len(sys.argv) > 2 else 43113
deadline = time.monotonic() + 30

with can.Bus(interface="udp_multicast", channel=channel, port=port) as bus:
    hello = can.Message(arbitration_id=0x123, data=bytes.fromhex("DEADBEEF"), is_extended_id=False)
    hello_fd = can.Message(arbitration_id=0x124, data=bytes(range(12)), is_extended_id=False, is_fd=True, bitrate_switch=True)
    replies = 0
    answered = False
    while replies < 2 and time.monotonic() < deadline:
        if not answered:
            bus.send(hello)
            bus.send(hello_fd)
        msg = bus.recv(timeout=0.05)
        if msg is None:
            continue
        if msg.arbitration_id in (0x321, 0x1ABCDEF0):
            answered = True
            bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=bytes(reversed(msg.data)), is_extended_id=msg.is_extended_id))
            replies += 1
    sys.exit(0 if replies == 2 else 1)
