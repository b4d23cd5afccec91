# Sourced by the scripts that run the project's binaries: sets $bin to their folder.
# HIL_BIN_DIR when set (scripts/test.sh points it at the binaries its one test build made, so CI
# compiles the workspace once); else a release build of what the script runs: the controller and
# the emulator (no Zenoh in them: the demo's first build stays short), or with
# `bins_need_bridge=1` set before sourcing, every binary of the workspace (hil-bridge too).
if [ -n "${HIL_BIN_DIR:-}" ]; then
  bin=$HIL_BIN_DIR
  for b in controller plant-emulator hil-bridge; do
    [ -x "$bin/$b" ] || { echo "$(basename "$0"): HIL_BIN_DIR=$bin has no $b" >&2; exit 1; }
  done
elif [ -n "${bins_need_bridge:-}" ]; then
  cargo build --release --locked -q --workspace --bins
  bin=target/release
else
  cargo build --release --locked -q -p controller-cli -p plant-emulator
  bin=target/release
fi

# A UDP bus private to this script run: group 239.74.163.SALT, a port from SALT and the shell's
# pid outside the ports the kernel lends to sockets that bind port 0 (32768-60999 by default),
# so that no other socket can hold it: from 20000 up to them, else above them, as
# bridge::transport::private_port_outside chooses.
private_udp_bus() {
  local low=32768 high=60999 first=20000 end=32768
  read -r low high < /proc/sys/net/ipv4/ip_local_port_range 2>/dev/null || true
  if [ "$low" -ge 21000 ]; then end=$low; elif [ "$high" -le 64535 ]; then first=$((high + 1)); end=65535; fi
  echo "udp:239.74.163.$1:$((first + ($$ * 7 + $1 * 131) % (end - first)))"
}

# Waits until FILE has a line matching PATTERN (a program's readiness line, e.g. the emulator's
# "six drives on BUS"), at most SECONDS (default 10); fails naming what it waited for.
wait_for_line() {
  local file=$1 pattern=$2 seconds=${3:-10} k
  for k in $(seq $((seconds * 20))); do
    grep -q -- "$pattern" "$file" 2>/dev/null && return 0
    sleep 0.05
  done
  echo "$(basename "$0"): no line matching '$pattern' in $file within $seconds s" >&2
  return 1
}
