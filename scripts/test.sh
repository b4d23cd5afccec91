#!/usr/bin/env bash
# The project's test command (README "Run the tests"; .ci/run calls exactly this).
#  1. cargo test --workspace (the vcan and python-can tests are #[ignore] there: they need a CAN
#     kernel or a python-can peer, and are run explicitly below, never silently skipped)
#  2. frames both ways with a real python-can peer, and the controller against python-canopen
#     LocalNode drives (a venv made here from PyPI)
#  3. SocketCAN on vcan0 for real, in a guest kernel (scripts/vcan-tests.sh)
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo test (workspace)"
# Fault tests that repeat an attempt (only on measured host-stall evidence) log it here.
export HIL_RETRY_LOG="$(pwd)/target/test-retries.log"
mkdir -p target && : > "$HIL_RETRY_LOG"
cargo test --workspace --locked 2>&1
if [ -s "$HIL_RETRY_LOG" ]; then
  echo "== repeated test attempts (host-stall evidence)"
  cat "$HIL_RETRY_LOG"
else
  echo "== no test attempt was repeated"
fi

echo "== python-can peer on the UDP multicast bus"
venv=target/pyvenv
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import can, msgpack, canopen" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q python-can msgpack canopen
fi
HIL_PYTHON="$(pwd)/$venv/bin/python" cargo test --locked -p bridge --test python_can -- --ignored 2>&1

echo "== python-canopen LocalNode drives (an independent CANopen stack) on the UDP multicast bus"
HIL_PYTHON="$(pwd)/$venv/bin/python" cargo test --locked -p hil-tests --test python_canopen -- --ignored --nocapture 2>&1

echo "== SocketCAN on vcan0 (guest kernel)"
scripts/vcan-tests.sh
