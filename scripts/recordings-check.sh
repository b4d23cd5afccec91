#!/usr/bin/env bash
# The recordings the field's tools open, read by those tools' own readers (scripts/test.sh):
#  1. a 6 s sim's MCAP (every channel) against its CSV trace, read by the Python mcap reader;
#  2. the same on the modelled CAN FD bus: /can and /log against the bus log, and its pcap
#     decoded by Wireshark's CANopen dissector (tshark) frame by frame against the bus log;
#  3. a real-time run over UDP: `hil-bridge dump --pcap` beside it against the dump's own candump
#     log, and the controller's `--bus-pcap` against its `--mcap` /can topic.
# Installs Debian's tshark when it is missing; without it the script fails, it never skips.
# Usage: recordings-check.sh PYTHON (a python with the mcap package: scripts/test.sh's venv).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:?usage: recordings-check.sh PYTHON}
bins_need_bridge=1 . scripts/bins.sh
if ! command -v tshark > /dev/null; then
  echo "recordings-check: installing tshark (Debian)"
  echo "wireshark-common wireshark-common/install-setuid boolean false" | debconf-set-selections
  apt-get -o DPkg::Lock::Timeout=300 update -qq
  DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300 install -y -qq tshark > /dev/null
fi
tshark --version | head -1
out=target/recordings
rm -rf "$out" && mkdir -p "$out"

echo "== a 6 s sim (no bus): every MCAP channel against the trace"
"$bin"/controller sim --law ftsm-dc --trace "$out/sim.csv" --mcap "$out/sim.mcap" > /dev/null
"$python" scripts/check_mcap.py "$out/sim.mcap" "$out/sim.csv" 0.001 --t0 0

echo "== a 6 s sim on the modelled CAN FD bus: MCAP and pcap against the bus log"
"$bin"/controller sim --law ftsm-dc --bus-model fd:1000000:5000000 --trace "$out/bus.csv" --mcap "$out/bus.mcap" --bus-log "$out/bus.log" --bus-pcap "$out/bus.pcap" > /dev/null
"$python" scripts/check_mcap.py "$out/bus.mcap" "$out/bus.csv" 0.001 --bus-log "$out/bus.log"
"$python" scripts/check_pcap.py "$out/bus.pcap" --log "$out/bus.log"

echo "== a real-time run over UDP: hil-bridge dump --pcap beside it, the controller's --bus-pcap and --mcap"
bus="udp:239.74.163.13:$((40000 + ($$ + 5) % 20000))"
"$bin"/hil-bridge dump --bus "$bus" --pcap "$out/dump.pcap" --log "$out/dump.log" > /dev/null &
dump=$!
sleep 0.3
"$bin"/plant-emulator --bus "$bus" 2> "$out/emu.log" &
emulator=$!
sleep 0.3
# The run may end early in a bad hour of the host; its frames, however many, are still checked.
"$bin"/controller run --bus "$bus" --duration 1 --no-telemetry --bus-pcap "$out/run.pcap" --mcap "$out/run.mcap" > "$out/run.txt" 2> "$out/ctl.log" || echo "recordings-check: the run ended early: $(tail -1 "$out/ctl.log")"
wait "$emulator" || true
sleep 0.3
kill -INT "$dump" && wait "$dump" || true
"$python" scripts/check_pcap.py "$out/dump.pcap" --log "$out/dump.log"
"$python" scripts/check_pcap.py "$out/run.pcap" --mcap "$out/run.mcap"
# What the dump heard of the controller's own frames (told, not asserted: a reader the host holds
# back past its 4 MiB receive buffer loses datagrams, and the kernel counts them).
sent() { tshark -r "$1" -d can.subdissector,canopen -Y 'can.id == 0x80 || (can.id >= 0x201 && can.id <= 0x27f) || (can.id >= 0x601 && can.id <= 0x67f) || can.id == 0' 2>/dev/null | wc -l; }
echo "recordings-check: the dump heard $(sent "$out/dump.pcap") of the $(sent "$out/run.pcap") SYNC, RPDO1, SDO request and NMT frames the controller captured"
echo "recordings-check: MCAP and pcap read by their tools' readers, equal to the runs' own records"
