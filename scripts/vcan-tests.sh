#!/usr/bin/env bash
# SocketCAN tests for real on a host kernel without CAN: boot a guest kernel that has vcan and
# the SJA1000 drivers, load can-dev, vcan, can, can-raw, sja1000, kvaser_pci (busybox insmod
# resolves no dependencies, hence the order), create vcan0 with the CAN FD MTU, bring up can0 and
# can1 (two emulated Kvaser PCI cards on one QEMU CAN bus: real controller drivers) at 1 Mbit/s
# with Debian's iproute2 (busybox's ip cannot set a bitrate; it is copied in with its libraries),
# run the workspace's test binaries (with their libraries) with --ignored, and report their exit code. Fails if
# any test fails or the guest gives no exit code. Installs its packages.
#
# Guest: Debian's kernel under QEMU with software emulation (TCG). Debian's user-mode-linux 6.1
# was the first choice (it runs as a process), but on hosts with AMX its init dies at once
# ("ptrace set fp regs failed, errno = 14"), as on this project's machines; /dev/kvm here is a
# slow nested emulation, so it is not used.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
command -v qemu-system-x86_64 >/dev/null 2>&1 || need+=(qemu-system-x86)
[ -x /bin/busybox ] || need+=(busybox-static)
[ -x /bin/ip ] || need+=(iproute2)
if [ ${#need[@]} -gt 0 ]; then
  echo "vcan-tests: installing ${need[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
# The guest's kernel: an installed one, else Debian's unpacked into target/guest-kernel
# (scripts/guest-kernel.sh; scripts/provision.sh unpacks it beside the build).
if ls /boot/vmlinuz-* > /dev/null 2>&1; then
  kernel_root=
else
  kernel_root=$(scripts/guest-kernel.sh target/guest-kernel)
fi
kernel=$(ls "$kernel_root"/boot/vmlinuz-* | sort -V | tail -n 1)
kver=${kernel##*/vmlinuz-}
mods=$kernel_root/lib/modules/$kver/kernel
can_modules="drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko net/can/can.ko net/can/can-raw.ko drivers/net/can/sja1000/sja1000.ko drivers/net/can/sja1000/kvaser_pci.ko"
for m in $can_modules; do
  [ -f "$mods/$m" ] || { echo "vcan-tests: $mods/$m is missing (kernel $kver)" >&2; exit 1; }
done

# The test binaries of the one workspace test build (scripts/test.sh hands its build's JSON in
# HIL_TEST_BUILD_JSON; run alone, this builds the same selection, which costs nothing when it is
# up to date). They are linked dynamically: their libraries go into the guest beside them.
# The integration tests are one binary per package, a module per file: each binary the guest
# runs, with the modules whose ignored tests need its CAN kernel.
guest_tests="transports hil"
guest_filters_transports="socketcan_vcan:: socketcan_sja1000::"
guest_filters_hil="hil_loop:: rt_no_alloc::"
json=${HIL_TEST_BUILD_JSON:-}
if [ -z "$json" ]; then
  echo "vcan-tests: building the workspace's test binaries"
  json=$(mktemp /tmp/hil-test-build.XXXXXX.json)
  if ! cargo test --workspace --locked --no-run --message-format=json-render-diagnostics > "$json"; then
    echo "vcan-tests: FAILED: the test binaries did not build" >&2
    exit 1
  fi
fi
bins=$(python3 - "$json" $guest_tests <<'PY'
import json, sys
wanted = set(sys.argv[2:])
found = {}
for line in open(sys.argv[1]):
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["kind"] == ["test"] and m["target"]["name"] in wanted:
        found[m["target"]["name"]] = m["executable"]
missing = wanted - set(found)
if missing:
    sys.exit(f"vcan-tests: the test build has no {', '.join(sorted(missing))}")
print("\n".join(found[n] for n in sys.argv[2:]))
PY
) || { echo "vcan-tests: FAILED: the guest's test binaries are not in the build" >&2; exit 1; }

work=$(mktemp -d /tmp/hil-guest.XXXXXX)
trap '[ -n "${KEEP_GUEST:-}" ] || rm -rf "$work"' EXIT
root=$work/root
mkdir -p "$root"/{bin,proc,sys,dev,tmp,mod,t,iproute2}
cp /bin/busybox "$root/bin/busybox"
for m in $can_modules; do cp "$mods/$m" "$root/mod/"; done
# Debian's ip, the test binaries and the libraries they link (the loader included).
cp -L /bin/ip "$root/iproute2/ip"
n=0
for b in $bins; do
  n=$((n + 1)); name=$(basename "${b%-*}")
  cp "$b" "$root/t/$name"
  filters_var=guest_filters_$name
  echo "echo '== guest: /t/$name --ignored ${!filters_var}'; /t/$name --ignored --test-threads=1 --nocapture ${!filters_var} || rc=1" >> "$root/run-tests"
done
for lib in $(ldd /bin/ip $bins | grep -o '/lib[^ ]*' | sort -u); do mkdir -p "$root$(dirname "$lib")"; cp -L "$lib" "$root$lib"; done
cat > "$root/init" <<'INIT'
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t devtmpfs dev /dev
# Shared memory for iceoryx2 (the HIL tests publish telemetry).
mkdir -p /dev/shm && mount -t tmpfs shm /dev/shm && mount -t tmpfs tmp /tmp
for m in can-dev vcan can can-raw sja1000 kvaser_pci; do insmod /mod/$m.ko || echo "guest: insmod $m failed"; done
IP=/iproute2/ip
$IP link add dev vcan0 type vcan && $IP link set vcan0 mtu 72 && $IP link set up vcan0 || echo "guest: vcan0 setup failed"
$IP link show vcan0
for c in can0 can1; do
  $IP link set $c type can bitrate 1000000 && $IP link set $c up || echo "guest: $c setup failed"
done
$IP -details link show can0 | head -n 4
rc=0
. /run-tests
for c in can0 can1; do echo "guest: $c"; $IP -details -statistics link show $c | grep -A1 -E "re-started|RX:|TX:" ; done
echo "HIL-GUEST-EXIT-CODE=$rc"
poweroff -f
INIT
chmod +x "$root/init"
(cd "$root" && find . | busybox cpio -o -H newc 2>/dev/null | gzip -1) > "$work/initrd.gz"

echo "vcan-tests: booting $kernel under qemu (TCG)"
start=$(date +%s.%N)
timeout 900 qemu-system-x86_64 -accel tcg -m 1024 -smp 1 -nographic -no-reboot -nodefaults -serial stdio \
  -object can-bus,id=canbus0 -device kvaser_pci,canbus=canbus0 -device kvaser_pci,canbus=canbus0 \
  -kernel "$kernel" -initrd "$work/initrd.gz" -append "console=ttyS0 rdinit=/init quiet panic=-1" \
  </dev/null >"$work/guest.log" 2>&1 || true
end=$(date +%s.%N)
tr -d '\r' < "$work/guest.log" | grep -E '^(test |test result|running|== guest|guest:|thread|.*vcan0:|.*can[01]:|  left| right)|panicked|assertion|FAILED|called `Result::unwrap|queue full|re-started|RX:|TX:|bitrate|^ +[0-9]+ +[0-9]+ +[0-9]+' || true
code=$(tr -d '\r' < "$work/guest.log" | sed -n 's/^HIL-GUEST-EXIT-CODE=\([0-9]*\)$/\1/p' | tail -n 1)
if [ -z "$code" ]; then
  echo "vcan-tests: FAILED: the guest gave no exit code; the end of its log:" >&2
  tail -n 40 "$work/guest.log" >&2
  exit 1
fi
python3 -c "print(f'vcan-tests: guest exit code $code, boot to power-off {$end-$start:.1f} s')"
[ "$code" = 0 ] || { echo "vcan-tests: FAILED" >&2; exit 1; }
