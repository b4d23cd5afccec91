#!/usr/bin/env python3
"""Six CiA 402 drives written with python-canopen's LocalNode, for tests/tests/hil/python_canopen.rs.

A CANopen stack the project did not write: python-canopen serves SDO (expedited and segmented),
NMT and the heartbeat; this file adds what a LocalNode leaves to its application: the PDOs it
runs (read from its own dictionary when NMT starts it, so it runs what the controller's boot
wrote there), a minimal CiA 402 state machine, and a trivial plant behind each drive.

Each drive is a rotary motor behind a ball screw (the worked example of docs/bus.md,
protocol/bus-rotary.toml): 2500 mNm rated torque, 2^17 increments per revolution, 10 mm lead,
90 % efficiency. Out of the box it carries CiA 402's predefined mappings (RPDO1 = controlword,
TPDO1 = statusword, TPDO2 = statusword + modes of operation display). Its plant is a mass on
the screw: F = 2π·η·T / lead, m·a = F (semi-implicit Euler), one communication cycle period
(0x1006) per SYNC (lockstep: plant time advances only with the SYNCs). Brakes hold the leg
unless operation is enabled.

Per CiA 301: TPDOs of type 1..240 are sent every n-th SYNC with the inputs sampled at the SYNC;
an RPDO of type 0..240 takes effect at the next SYNC, 254/255 on arrival. PDO parameters may be
written only in pre-operational (abort 0x08000022 otherwise).

It exits when every drive has been sent NMT stop (or on --timeout), writing --log: per SYNC the
true leg positions (m) and the increments sent.
"""
import argparse
import json
import math
import struct
import sys
import threading
import time

import canopen
from canopen import objectdictionary as odm
from canopen.sdo import SdoAbortedError

RATED_TORQUE_MNM = 2500
INCREMENTS_PER_REV = 1 << 17
LEAD_M = 0.01
EFFICIENCY = 0.9
DEVICE_NAME = "python-canopen CiA 402 test drive (LocalNode)"

# CiA 402 statusword bits of each state (plus bit 9, remote; bit 4, voltage enabled, when on).
STATUSWORD = {
    "switch_on_disabled": 0x0040,
    "ready_to_switch_on": 0x0021,
    "switched_on": 0x0023,
    "operation_enabled": 0x0027,
    "quick_stop_active": 0x0007,
    "fault": 0x0008,
}


def variable(name, index, subindex, data_type, default, access="rw", mappable=False):
    v = odm.ODVariable(name, index, subindex)
    v.data_type, v.default, v.access_type, v.pdo_mappable = data_type, default, access, mappable
    return v


def record(name, index, members):
    r = odm.ODRecord(name, index)
    for m in members:
        r.add_member(m)
    return r


def pdo_records(od, comm, mapping, cob_id, transmission, entries):
    od.add_object(record(f"PDO communication {comm:#06x}", comm, [
        variable("Highest sub-index", comm, 0, odm.UNSIGNED8, 2, "ro"),
        variable("COB-ID", comm, 1, odm.UNSIGNED32, cob_id),
        variable("Transmission type", comm, 2, odm.UNSIGNED8, transmission),
    ]))
    members = [variable("Number of mapped objects", mapping, 0, odm.UNSIGNED8, len(entries))]
    for k in range(1, 9):
        members.append(variable(f"Mapped object {k}", mapping, k, odm.UNSIGNED32, entries[k - 1] if k <= len(entries) else 0))
    od.add_object(record(f"PDO mapping {mapping:#06x}", mapping, members))


def drive_dictionary(node):
    od = odm.ObjectDictionary()
    add = od.add_object
    add(variable("Device type", 0x1000, 0, odm.UNSIGNED32, 0x0002_0192, "ro"))  # servo drive, profile 402
    add(variable("Error register", 0x1001, 0, odm.UNSIGNED8, 0, "ro"))
    add(variable("Communication cycle period", 0x1006, 0, odm.UNSIGNED32, 0))
    add(variable("Manufacturer device name", 0x1008, 0, odm.VISIBLE_STRING, DEVICE_NAME, "const"))
    add(record("Consumer heartbeat time", 0x1016, [
        variable("Highest sub-index", 0x1016, 0, odm.UNSIGNED8, 1, "ro"),
        variable("Consumer heartbeat time 1", 0x1016, 1, odm.UNSIGNED32, 0),
    ]))
    add(variable("Producer heartbeat time", 0x1017, 0, odm.UNSIGNED16, 100))
    add(record("Identity object", 0x1018, [
        variable("Highest sub-index", 0x1018, 0, odm.UNSIGNED8, 4, "ro"),
        variable("Vendor-ID", 0x1018, 1, odm.UNSIGNED32, 0x0000_0000, "ro"),
        variable("Product code", 0x1018, 2, odm.UNSIGNED32, 0x0000_0402, "ro"),
        variable("Revision number", 0x1018, 3, odm.UNSIGNED32, 0x0002_0004, "ro"),
        variable("Serial number", 0x1018, 4, odm.UNSIGNED32, 1000 + node, "ro"),
    ]))
    entry = lambda index, bits: index << 16 | bits
    # CiA 402's predefined connection set.
    pdo_records(od, 0x1400, 0x1600, 0x200 + node, 255, [entry(0x6040, 16)])
    pdo_records(od, 0x1401, 0x1601, 0x300 + node, 255, [entry(0x6040, 16), entry(0x6060, 8)])
    pdo_records(od, 0x1800, 0x1A00, 0x180 + node, 255, [entry(0x6041, 16)])
    pdo_records(od, 0x1801, 0x1A01, 0x280 + node, 255, [entry(0x6041, 16), entry(0x6061, 8)])
    add(variable("Controlword", 0x6040, 0, odm.UNSIGNED16, 0, "rw", True))
    add(variable("Statusword", 0x6041, 0, odm.UNSIGNED16, 0, "ro", True))
    add(variable("Modes of operation", 0x6060, 0, odm.INTEGER8, 0, "rw", True))
    add(variable("Modes of operation display", 0x6061, 0, odm.INTEGER8, 0, "ro", True))
    add(variable("Position actual value", 0x6064, 0, odm.INTEGER32, 0, "ro", True))
    add(variable("Velocity actual value", 0x606C, 0, odm.INTEGER32, 0, "ro", True))
    add(variable("Target torque", 0x6071, 0, odm.INTEGER16, 0, "rw", True))
    add(variable("Max torque", 0x6072, 0, odm.UNSIGNED16, 3000))
    add(variable("Motor rated torque", 0x6076, 0, odm.UNSIGNED32, RATED_TORQUE_MNM))
    add(variable("Torque actual value", 0x6077, 0, odm.INTEGER16, 0, "ro", True))
    return od


class Drive:
    """One LocalNode, its CiA 402 state machine and its mass on a screw."""

    def __init__(self, network, node, length_m, mass_kg):
        self.node = canopen.LocalNode(node, drive_dictionary(node))
        network.add_node(self.node)
        self.id = node
        self.state = "switch_on_disabled"  # not ready to switch on passes by itself at power-up
        self.controlword = 0
        self.x, self.v, self.mass = length_m, 0.0, mass_kg
        self.torque_per_mille = 0
        self.pending = None  # a synchronous RPDO's (controlword, torque) until the next SYNC
        self.rpdo_synchronous = False
        self.sync_count = 0
        self.operational = False
        self.stopped = False
        self.sent_statusword = None
        self.node.add_write_callback(self.on_write)
        self.node.add_read_callback(self.on_read)
        for m in self.node.rpdo.map.values():
            m.add_callback(self.on_rpdo)
        # Boot-up, then pre-operational (which starts the 0x1017 heartbeat).
        self.node.nmt.state = "INITIALISING"
        self.node.nmt.state = "PRE-OPERATIONAL"

    def value(self, index, subindex=0):
        return self.node.sdo[index].raw if subindex == 0 else self.node.sdo[index][subindex].raw

    def statusword(self):
        sw = STATUSWORD[self.state] | 0x0200
        return sw | 0x0010 if self.state in ("operation_enabled", "quick_stop_active") else sw

    # -- SDO side effects -------------------------------------------------------------------
    def on_write(self, index, subindex, od, data):
        if 0x1400 <= index <= 0x1BFF and self.operational:
            raise SdoAbortedError(0x08000022)  # not in the present device state
        if index == 0x6040:
            self.apply_controlword(struct.unpack("<H", data)[0])

    def on_read(self, index, subindex, od):
        if index == 0x6041:
            return self.statusword()
        if index == 0x6061:
            return self.value(0x6060)
        if index == 0x6064:
            return self.position_increments()
        if index == 0x606C:
            return self.velocity_increments()
        return None

    # -- CiA 402 ---------------------------------------------------------------------------
    def apply_controlword(self, cw):
        s, rising_reset = self.state, cw & 0x80 and not self.controlword & 0x80
        self.controlword = cw
        if s == "fault":
            if rising_reset:
                self.state = "switch_on_disabled"
        elif cw & 0x02 == 0:  # disable voltage
            self.state = "switch_on_disabled"
        elif cw & 0x04 == 0:  # quick stop
            self.state = "quick_stop_active" if s == "operation_enabled" else "switch_on_disabled"
        elif cw & 0x8F == 0x0F and s in ("switched_on", "operation_enabled") and self.value(0x6060) == 10:
            self.state = "operation_enabled"
        elif cw & 0x8F == 0x07 and s in ("ready_to_switch_on", "switched_on", "operation_enabled"):
            self.state = "switched_on"
        elif cw & 0x87 == 0x06 and s in ("switch_on_disabled", "ready_to_switch_on", "switched_on", "operation_enabled"):
            self.state = "ready_to_switch_on"
        self.send_status_if_changed()

    def send_status_if_changed(self):
        sw = self.statusword()
        if not self.operational or sw == self.sent_statusword:
            return
        for m in self.node.tpdo.map.values():
            if m.enabled and m.trans_type in (254, 255) and any(v.index == 0x6041 for v in m.map):
                self.fill(m)
                m.transmit()
        self.sent_statusword = sw

    # -- PDOs -------------------------------------------------------------------------------
    def on_nmt(self):
        if self.node.nmt.state == "INITIALISING":
            # A reset: python-canopen's NmtSlave leaves its end to the application, which ends
            # it as a device does, by its boot-up and pre-operational (the heartbeat restarts).
            self.node.nmt.state = "INITIALISING"
            self.node.nmt.state = "PRE-OPERATIONAL"
        operational = self.node.nmt.state == "OPERATIONAL"
        if operational and not self.operational:
            # Run what the dictionary holds now (the controller's boot may have rewritten it).
            self.node.tpdo.read()
            self.node.rpdo.read()
            rpdo1 = self.node.rpdo.map[1]
            self.rpdo_synchronous = rpdo1.trans_type <= 240
            self.operational = True
            self.sent_statusword = None
            self.send_status_if_changed()
        elif not operational:
            self.operational = False
        if self.node.nmt.state == "STOPPED":
            self.stopped = True
            self.state = "switch_on_disabled"

    def on_rpdo(self, pdo_map):
        if not self.operational:
            return
        values = {v.index: v.raw for v in pdo_map.map}
        cw = values.get(0x6040, self.controlword)
        torque = values.get(0x6071, self.torque_per_mille)
        if self.rpdo_synchronous and pdo_map.trans_type <= 240:
            self.pending = (cw, torque)
        else:
            self.actuate(cw, torque)

    def actuate(self, cw, torque):
        self.torque_per_mille = torque
        if cw != self.controlword:
            self.apply_controlword(cw)

    def position_increments(self):
        return int(round(self.x / LEAD_M * INCREMENTS_PER_REV))

    def velocity_increments(self):
        return int(round(self.v / LEAD_M * INCREMENTS_PER_REV))

    def fill(self, pdo_map):
        for v in pdo_map.map:
            if v.index in (0x6041, 0x6061, 0x6064, 0x606C):
                v.raw = self.on_read(v.index, 0, None)

    def on_sync(self):
        """The period that just ended is integrated with the command that was in effect, the
        inputs are sampled and sent, then a synchronous command takes effect (so it acts over
        the next period: CiA 301's one period of delay)."""
        if not self.operational:
            return None
        if self.sync_count > 0:
            self.step(self.value(0x1006) * 1e-6)
        self.sync_count += 1
        sampled = (self.x, self.position_increments())
        for m in self.node.tpdo.map.values():
            if m.enabled and 1 <= m.trans_type <= 240 and self.sync_count % m.trans_type == 0:
                self.fill(m)
                m.transmit()
        if self.pending is not None:
            self.actuate(*self.pending)
            self.pending = None
        return sampled

    def step(self, dt):
        if self.state != "operation_enabled":
            self.v = 0.0  # the brake holds the leg
            return
        limit = self.value(0x6072)
        per_mille = max(-limit, min(limit, self.torque_per_mille))
        torque_nm = per_mille / 1000.0 * self.value(0x6076) / 1000.0
        force_n = 2.0 * math.pi * EFFICIENCY * torque_nm / LEAD_M
        self.v += force_n / self.mass * dt
        self.x += self.v * dt


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channel", required=True, help="multicast group of the udp_multicast bus")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--nodes", default="1,2,3,4,5,6")
    ap.add_argument("--lengths", required=True, help="initial leg lengths (m), one per node")
    ap.add_argument("--mass", type=float, default=20.0, help="moving mass per leg (kg)")
    ap.add_argument("--log", required=True)
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args()
    nodes = [int(n) for n in a.nodes.split(",")]
    lengths = [float(x) for x in a.lengths.split(",")]
    if len(lengths) != len(nodes):
        sys.exit(f"--lengths: {len(lengths)} values for {len(nodes)} nodes")

    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=a.channel, port=a.port)
    drives = [Drive(network, n, l, a.mass) for n, l in zip(nodes, lengths)]
    done = threading.Event()
    log = {"nodes": nodes, "positions_m": [], "increments": []}
    lock = threading.Lock()

    def on_nmt(can_id, data, timestamp):
        # Called after each LocalNode's own NMT handler (subscribed first), in the notifier thread.
        for d in drives:
            d.on_nmt()
        if all(d.stopped for d in drives):
            done.set()

    def on_sync(can_id, data, timestamp):
        sampled = [d.on_sync() for d in drives]
        if all(s is not None for s in sampled):
            with lock:
                log["positions_m"].append([s[0] for s in sampled])
                log["increments"].append([s[1] for s in sampled])

    network.subscribe(0x000, on_nmt)
    network.subscribe(0x080, on_sync)
    ok = done.wait(a.timeout)
    time.sleep(0.05)
    network.disconnect()
    with lock, open(a.log, "w") as f:
        json.dump(log, f)
    print(f"canopen_drives: {len(log['positions_m'])} SYNCs logged, "
          f"{'stopped by NMT' if ok else 'TIMEOUT'}", file=sys.stderr)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
