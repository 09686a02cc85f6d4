#!/usr/bin/env bash
# System packages for QuadWBG-MS: Mesa's lavapipe Vulkan driver (Mesa >= 24.3), libusb for
# Open3D, ffmpeg for videos. Idempotent; needs root (or sudo) on Debian 12 or 13.
set -euo pipefail

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive

mesa_version() {
    dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^[0-9]+://; s/[-~+].*//' || true
}

mesa_ok() {
    local v; v=$(mesa_version)
    [ -n "$v" ] && [ "$(printf '%s\n24.3\n' "$v" | sort -V | head -n1)" = "24.3" ]
}

need_pkgs=()
for p in libvulkan1 libusb-1.0-0 libgomp1 ffmpeg; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need_pkgs+=("$p")
done

if mesa_ok && [ ${#need_pkgs[@]} -eq 0 ]; then
    echo "system packages: ok (mesa-vulkan-drivers $(mesa_version))"
    exit 0
fi

debian_major=$(cut -d. -f1 /etc/debian_version 2>/dev/null || echo unknown)
case "$debian_major" in
    12)
        if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
            echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.list >/dev/null
        fi
        $SUDO apt-get update -q
        mesa_ok || $SUDO apt-get install -y -q -t bookworm-backports mesa-vulkan-drivers
        ;;
    13|trixie*)
        $SUDO apt-get update -q
        mesa_ok || $SUDO apt-get install -y -q mesa-vulkan-drivers
        ;;
    *)
        echo "unsupported system (/etc/debian_version: $(cat /etc/debian_version 2>/dev/null || echo missing));" \
             "install Mesa >= 24.3 (mesa-vulkan-drivers) by hand" >&2
        exit 1
        ;;
esac
if [ ${#need_pkgs[@]} -gt 0 ]; then $SUDO apt-get install -y -q "${need_pkgs[@]}"; fi
mesa_ok || { echo "mesa-vulkan-drivers $(mesa_version) is older than 24.3" >&2; exit 1; }
echo "system packages: installed (mesa-vulkan-drivers $(mesa_version))"
