#!/usr/bin/env bash
# The recordings the field's tools open, read by those tools' own readers (scripts/test.sh):
#  1. a 6 s sim's MCAP (every channel) against its CSV trace, read by the Python mcap reader;
#  2. the same on the modelled CAN FD bus: /can and /log against the bus log, and its pcap
#     decoded by Wireshark's CANopen dissector (tshark) frame by frame against the bus log;
#  3. a real-time run over UDP: `hil-bridge dump --pcap` beside it against the dump's own candump
#     log, and the controller's `--bus-pcap` against its `--mcap` /can topic;
#  4. report.html of that run, of a lockstep run (completed) and of a run whose drives died (ended
#     early) in headless chromium (scripts/check_page.py): the verdict in view on a phone and a
#     desk screen, the percentile table, no request leaving the page, screenshots.
# Installs Debian's tshark and chromium when missing; without them the script fails, never skips.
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
if ! command -v chromium > /dev/null; then
  echo "recordings-check: installing chromium (Debian)"
  apt-get -o DPkg::Lock::Timeout=300 update -qq
  DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300 install -y -qq chromium > /dev/null
fi
tshark --version | head -1
chromium --version
out=target/recordings
rm -rf "$out" && mkdir -p "$out"

echo "== a 6 s sim (no bus): every MCAP channel against the trace"
"$bin"/controller sim --law ftsm-dc --trace "$out/sim.csv" --mcap "$out/sim.mcap" > /dev/null
"$python" scripts/check_mcap.py "$out/sim.mcap" "$out/sim.csv" 0.001 --t0 0 --layout assets/foxglove-layout.json
"$bin"/controller sim --law asstc --actuator ballscrew-servo --trace "$out/actuator.csv" --mcap "$out/actuator.mcap" > /dev/null
"$python" scripts/check_mcap.py "$out/actuator.mcap" "$out/actuator.csv" 0.001 --t0 0

echo "== a 6 s sim on the modelled CAN FD bus: MCAP and pcap against the bus log"
"$bin"/controller sim --law ftsm-dc --bus-model fd:1000000:5000000 --trace "$out/bus.csv" --mcap "$out/bus.mcap" --bus-log "$out/bus.log" --bus-pcap "$out/bus.pcap" > /dev/null
"$python" scripts/check_mcap.py "$out/bus.mcap" "$out/bus.csv" 0.001 --bus-log "$out/bus.log"
"$python" scripts/check_pcap.py "$out/bus.pcap" --log "$out/bus.log"

echo "== a real-time run over UDP: hil-bridge dump --pcap beside it, the controller's --bus-pcap and --mcap"
bus=$(private_udp_bus 13)
"$bin"/hil-bridge dump --bus "$bus" --pcap "$out/dump.pcap" --log "$out/dump.log" > /dev/null &
dump=$!
sleep 0.3
"$bin"/plant-emulator --bus "$bus" 2> "$out/emu.log" &
emulator=$!
sleep 0.3
# The run may end early in a bad hour of the host; its frames, however many, are still checked.
"$bin"/controller run --bus "$bus" --duration 1 --no-telemetry  --bus-pcap "$out/run.pcap" --mcap "$out/run.mcap" --report "$out/rt-report" > "$out/run.txt" 2> "$out/ctl.log" || echo "recordings-check: the run ended early: $(tail -1 "$out/ctl.log")"
wait "$emulator" || true
sleep 0.3
kill -INT "$dump" && wait "$dump" || true
"$python" scripts/check_pcap.py "$out/dump.pcap" --log "$out/dump.log"
"$python" scripts/check_pcap.py "$out/run.pcap" --mcap "$out/run.mcap"
# What the dump heard of the controller's own frames (told, not asserted: a reader the host holds
# back past its 4 MiB receive buffer loses datagrams, and the kernel counts them).
sent() { tshark -r "$1" -d can.subdissector,canopen -Y 'can.id == 0x80 || (can.id >= 0x201 && can.id <= 0x27f) || (can.id >= 0x601 && can.id <= 0x67f) || can.id == 0' 2>/dev/null | wc -l; }
echo "recordings-check: the dump heard $(sent "$out/dump.pcap") of the $(sent "$out/run.pcap") SYNC, RPDO1, SDO request and NMT frames the controller captured"

echo "== report.html in headless chromium: a real-time run, a lockstep run, a run whose drives died"
bus=$(private_udp_bus 14)
"$bin"/plant-emulator --bus "$bus" --lockstep 2> "$out/emu-lockstep.log" &
emulator=$!
sleep 0.3
"$bin"/controller run --bus "$bus" --lockstep --duration 1 --no-telemetry --report "$out/lockstep-report" > /dev/null 2> "$out/ctl-lockstep.log"
wait "$emulator" || true
"$bin"/plant-emulator --bus "$bus" 2> "$out/emu-killed.log" &
emulator=$!
sleep 0.3
"$bin"/controller run --bus "$bus" --duration 4 --no-telemetry --report "$out/stopped-report" > /dev/null 2> "$out/ctl-stopped.log" &
controller=$!
sleep 2.5
{ kill -KILL "$emulator"; wait "$emulator"; } 2> /dev/null || true
if wait "$controller"; then echo "recordings-check: the controller did not see its drives die"; exit 1; fi
grep -q "ended early" "$out/ctl-stopped.log" || { cat "$out/ctl-stopped.log"; exit 1; }
# The verdict in view at the top, the five rows of the table, nothing wider than the screen.
page_check='(() => { const v = document.getElementById("verdict"); if (!v) return "no #verdict";
  const r = v.getBoundingClientRect(); if (!(r.width > 0 && r.height > 0 && r.bottom <= innerHeight)) return "the verdict is not in view: " + JSON.stringify(r);
  const rows = document.querySelectorAll("#percentiles tbody tr").length; if (rows !== 5) return rows + " table rows";
  const wide = document.documentElement.scrollWidth; if (wide > innerWidth + 1) return "the page is " + wide + " px wide in " + innerWidth;
  return "ok"; })()'
for kind in rt lockstep stopped; do
  report="$out/$kind-report"
  verdict=$("$python" -c 'import json,sys; print(json.load(open(sys.argv[1]))["verdict"])' "$report/latency.json")
  case $kind in
    stopped) banner='document.getElementById("stopped") ? "ok" : "no ended-early banner"' ;;
    lockstep) banner='document.getElementById("stopped") ? "an ended-early banner on a completed run" : "ok"' ;;
    rt) banner='"ok"' ;;
  esac
  timeout -k 5 120 "$python" scripts/check_page.py "$report/report.html" "$out/page-$kind" --expect "$verdict" --expect wakeup --expect bus_rtt --check "$page_check" --check "$banner" < /dev/null
done
echo "recordings-check: MCAP, pcap and report.html read by their tools, equal to the runs' own records"
