#!/usr/bin/env bash
# SocketCAN tests for real, on a kernel without CAN: boot Debian's user-mode-linux kernel (an
# ordinary process; it has CONFIG_CAN=m and CONFIG_CAN_VCAN=m), load can-dev, vcan, can, can-raw,
# create vcan0 (FD MTU), and run the statically linked test binaries with --ignored inside it,
# with the host's tree mounted through hostfs. Fails if any test fails or the guest gives no
# exit code. Installs its packages itself (root: apt-get; user-mode-linux, busybox-static).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

need=()
command -v linux.uml >/dev/null 2>&1 || need+=(user-mode-linux)
[ -x /bin/busybox ] && /bin/busybox ip 2>&1 | grep -q link || need+=(busybox-static)
if [ ${#need[@]} -gt 0 ]; then
  echo "vcan-tests: installing ${need[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi
modules=$(ls -d /usr/lib/uml/modules/*/kernel | head -n 1)
[ -d "$modules" ] || { echo "vcan-tests: no UML kernel modules under /usr/lib/uml/modules" >&2; exit 1; }

# Static test binaries: the guest runs them from hostfs with no dynamic loader set up for them.
target=x86_64-unknown-linux-gnu
echo "vcan-tests: building static test binaries"
bins=$(RUSTFLAGS="-C target-feature=+crt-static" cargo test --locked --release -p bridge --test socketcan_vcan \
  --target "$target" --no-run --message-format=json 2>/dev/null \
  | python3 -c 'import json,sys
for l in sys.stdin:
    m=json.loads(l)
    if m.get("reason")=="compiler-artifact" and m.get("executable") and m["target"]["kind"]==["test"]: print(m["executable"])')
[ -n "$bins" ] || { echo "vcan-tests: no test binary was built" >&2; exit 1; }

work=$(mktemp -d /tmp/hil-uml.XXXXXX)
trap '[ -n "${KEEP_UML:-}" ] || rm -rf "$work"' EXIT
mkdir -p "$work/rootfs"/{bin,proc,sys,dev,host,tmp}
cp /bin/busybox "$work/rootfs/bin/busybox"
{
  echo '#!/bin/busybox sh'
  echo '/bin/busybox --install -s /bin'
  echo 'mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t hostfs none /host'
  echo "m=/host$modules"
  echo 'insmod $m/drivers/net/can/dev/can-dev.ko && insmod $m/drivers/net/can/vcan.ko && insmod $m/net/can/can.ko && insmod $m/net/can/can-raw.ko || echo "insmod failed"'
  echo 'ip link add dev vcan0 type vcan && ip link set vcan0 mtu 72 && ip link set up vcan0 || echo "vcan0 setup failed"'
  echo 'ip link show vcan0'
  echo 'rc=0'
  for b in $bins; do
    echo "echo \"== guest: $b --ignored\"; /host$b --ignored --test-threads=1 || rc=1"
  done
  echo "echo \$rc > /host$work/exit-code"
  echo 'poweroff -f'
} > "$work/rootfs/init"
chmod +x "$work/rootfs/init"

echo "vcan-tests: booting user-mode-linux"
start=$(date +%s.%N)
# A guest that hangs is killed; its output goes to the log and is shown.
timeout 300 linux.uml mem=512M rootfstype=hostfs rootflags="$work/rootfs" rw init=/init con=null con0=fd:0,fd:1 \
  </dev/null >"$work/guest.log" 2>&1 || true
end=$(date +%s.%N)
grep -v -E '^(\[ *[0-9.]+\] )?(Linux version|Kernel command line|Memory|Checking|Calibrating|mconsole|VFS|NET:|Freeing|Run /init)' "$work/guest.log" \
  | grep -E 'test |test result|panicked|guest:|failed|vcan0|error' || true
if [ ! -f "$work/exit-code" ]; then
  echo "vcan-tests: FAILED: the guest gave no exit code; its log:" >&2
  tail -n 40 "$work/guest.log" >&2
  exit 1
fi
rc=$(cat "$work/exit-code")
printf 'vcan-tests: guest exit code %s, boot to power-off %.1f s\n' "$rc" "$(echo "$end - $start" | bc -l 2>/dev/null || python3 -c "print($end-$start)")"
[ "$rc" = 0 ] || { echo "vcan-tests: FAILED" >&2; exit 1; }
