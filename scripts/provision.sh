#!/usr/bin/env bash
# What the test command's later phases need from outside the Rust toolchain, fetched and installed
# in one go: Debian's tshark and chromium (scripts/recordings-check.sh), qemu, a kernel with
# SocketCAN (unpacked, not installed: scripts/guest-kernel.sh), busybox and iproute2 (scripts/vcan-tests.sh), and the python venv from PyPI
# (python-can, msgpack, canopen, hyperqueue, mcap, mcap-protobuf-support, polars) and the node
# packages (scripts/node). scripts/test.sh starts it beside the
# workspace's build, which needs none of it; each phase still installs what is missing itself.
#   scripts/provision.sh VENV_DIR
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${1:?usage: provision.sh VENV_DIR}
# As the phases install them: the recordings' tools with their recommends, the guest's without.
recordings=() guest=()
command -v tshark > /dev/null || recordings+=(tshark)
command -v chromium > /dev/null || recordings+=(chromium)
# Node.js is on this machine kind; Debian's where it is not (scripts/live-check.sh).
command -v npm > /dev/null || recordings+=(nodejs npm)
command -v qemu-system-x86_64 > /dev/null || guest+=(qemu-system-x86)
[ -x /bin/busybox ] || guest+=(busybox-static)
[ -x /bin/ip ] || guest+=(iproute2)
if [ $((${#recordings[@]} + ${#guest[@]})) -gt 0 ] && command -v apt-get > /dev/null; then
  echo "provision: installing ${recordings[*]} ${guest[*]} (Debian)"
  echo "wireshark-common wireshark-common/install-setuid boolean false" | debconf-set-selections
  apt-get -o DPkg::Lock::Timeout=300 update -qq
  install() { DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300 install -y -qq "$@" > /dev/null; }
  [ ${#recordings[@]} -eq 0 ] || install "${recordings[@]}"
  [ ${#guest[@]} -eq 0 ] || install --no-install-recommends "${guest[@]}"
fi
# The guest's kernel unpacked, not installed (no initramfs built for this host: scripts/guest-kernel.sh).
if ! ls /boot/vmlinuz-* > /dev/null 2>&1 && command -v apt-get > /dev/null; then
  echo "provision: Debian's kernel for the guest, unpacked: $(scripts/guest-kernel.sh target/guest-kernel)"
fi
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import can, msgpack, canopen, hyperqueue, mcap, mcap_protobuf, polars" 2> /dev/null; then
  echo "provision: python venv $venv from PyPI"
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q python-can msgpack canopen hyperqueue mcap mcap-protobuf-support polars
fi
# Foxglove's TypeScript client and MCAP reader (scripts/live-check.sh), pinned by the lock file.
if [ ! -d scripts/node/node_modules/@foxglove/ws-protocol ]; then
  echo "provision: node packages from npm (scripts/node)"
  npm ci --prefix scripts/node --no-audit --no-fund --ignore-scripts > /dev/null
fi
echo "provision: done"
