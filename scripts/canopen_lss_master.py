"""python-canopen's LSS master (CiA 305) commissioning our emulated drives: fast_scan finds each
drive without a node id, configure_node_id gives it the node id its serial number maps to,
store_configuration stores it, and switching back to waiting lets it take the id. Prints one JSON
line per drive found, then exits 0 when every serial given was found.

Used by tests/tests/hil/python_canopen.rs (an independent LSS master against our LSS slaves)."""

import argparse
import json
import sys

import canopen


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channel", required=True, help="multicast group of the udp_multicast bus")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--assign", required=True, help="SERIAL=NODE,... (serials in hex or decimal)")
    ap.add_argument("--timeout", type=float, default=0.05, help="LSS answer timeout (s): each fastscan bit nobody answers costs it")
    a = ap.parse_args()
    wanted = {}
    for pair in a.assign.split(","):
        serial, node = pair.split("=")
        wanted[int(serial, 0)] = int(node)
    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=a.channel, port=a.port)
    try:
        lss = network.lss
        lss.RESPONSE_TIMEOUT = a.timeout
        lss.send_switch_state_global(lss.WAITING_STATE)
        found = {}
        for _ in range(len(wanted) + 2):
            ok, address = lss.fast_scan()
            if not ok:
                break
            vendor, product, revision, serial = address
            node = wanted.get(serial)
            if node is None:
                print(json.dumps({"error": "serial not assigned", "serial": serial}), flush=True)
                return 2
            lss.configure_node_id(node)
            lss.store_configuration()
            # Back to waiting: the drive takes its first node id.
            lss.send_switch_state_global(lss.WAITING_STATE)
            found[serial] = node
            print(json.dumps({"vendor": vendor, "product": product, "revision": revision, "serial": serial, "node": node}), flush=True)
        missing = sorted(set(wanted) - set(found))
        if missing:
            print(json.dumps({"error": "not found", "serials": missing}), flush=True)
            return 1
        return 0
    finally:
        network.disconnect()


if __name__ == "__main__":
    sys.exit(main())
