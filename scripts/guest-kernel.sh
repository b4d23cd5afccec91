#!/usr/bin/env bash
# Debian's kernel for the SocketCAN guest (scripts/vcan-tests.sh), unpacked, not installed: the
# guest needs its vmlinuz and six modules, not an initramfs for this host (installing the package
# builds one: the guest's installs took 66 s wall and 74 s of CPU that way, beside the test build,
# 2026-12-25). Prints the unpacked tree (DIR/root, with boot/vmlinuz-* and lib/modules/*).
#   scripts/guest-kernel.sh DIR
set -euo pipefail
dir=${1:?usage: guest-kernel.sh DIR}
if ! ls "$dir"/root/boot/vmlinuz-* > /dev/null 2>&1; then
  apt-cache show linux-image-amd64 > /dev/null 2>&1 || apt-get -o DPkg::Lock::Timeout=300 update -qq
  pkg=$(apt-cache depends linux-image-amd64 | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')
  [ -n "$pkg" ] || { echo "guest-kernel: no kernel package behind Debian's linux-image-amd64" >&2; exit 1; }
  rm -rf "$dir/root" "$dir"/*.deb && mkdir -p "$dir"
  # As root apt cannot hand the download to its own user: said once, harmless.
  (cd "$dir" && apt-get download -qq "$pkg" 2>&1 | grep -v 'unsandboxed as root' >&2 || true)
  deb=$(ls "$dir"/*.deb 2> /dev/null | head -1)
  [ -n "$deb" ] || { echo "guest-kernel: $pkg did not download" >&2; exit 1; }
  dpkg-deb -x "$deb" "$dir/root"
  rm -f "$deb"
fi
echo "$dir/root"
