#!/usr/bin/env bash
# tests/hil/setup.sh — prepare the host for tests/hil/vm.sh (idempotent).
#
#  * installs (only when missing) the Debian packages the VM runner needs:
#      qemu-system-x86 busybox-static cpio kmod can-utils xz-utils
#  * downloads (apt-get download, NOT install) the versioned kernel package
#    that the linux-image-amd64 metapackage depends on and unpacks it with
#    dpkg-deb -x into the cache dir ${EATR_HIL_CACHE:-<repo>/target/hil}.
#
# Re-running it is cheap: nothing is installed or downloaded twice.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
cache="${EATR_HIL_CACHE:-$repo/target/hil}"

log() { printf 'hil-setup: %s\n' "$*" >&2; }
die() { printf 'hil-setup: ERROR: %s\n' "$*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || SUDO=sudo
SUDO="${SUDO:-}"
command -v apt-get >/dev/null || die "apt-get not found: this script supports Debian/Ubuntu hosts only"

# ---- 1. host packages -------------------------------------------------------
# systemd: `systemd-analyze verify` of the units (daemon/tests/systemd.rs). libclang-dev: the
# `v4l` crate generates its V4L2 bindings with bindgen at build time. ffmpeg: datasets whose
# views are videos (`--video`; dataset/tests/video.rs, tools/tests/learning.rs). lld: the
# linker of tests/run-all.sh's build (tools/cc-lld).
pkgs=(qemu-system-x86 busybox-static cpio kmod can-utils xz-utils systemd libclang-dev ffmpeg lld)
missing=()
for p in "${pkgs[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
        missing+=("$p")
    fi
done
updated=0
apt_update() {
    if [ "$updated" = 0 ]; then
        log "apt-get update"
        $SUDO apt-get update -q >/dev/null || die "apt-get update failed (network / apt sources?)"
        updated=1
    fi
}
if [ "${#missing[@]}" -gt 0 ]; then
    apt_update
    log "installing: ${missing[*]}"
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null \
        || die "apt-get install ${missing[*]} failed"
else
    log "host packages present: ${pkgs[*]}"
fi
# numpy: the numerical references of the network and the encoders (tools/tests/); pip:
# tools/fetch-encoders.sh. The `python3` on PATH may not be Debian's, so check it, not dpkg.
if ! python3 -c 'import numpy' 2>/dev/null; then
    if [ "$(command -v python3 || true)" = /usr/bin/python3 ] || ! command -v python3 >/dev/null; then
        apt_update
        log "installing: python3 python3-numpy python3-pip"
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends python3 python3-numpy python3-pip >/dev/null \
            || die "apt-get install python3-numpy failed"
    else
        log "pip install numpy (for $(command -v python3))"
        python3 -m pip install -q numpy || die "pip install numpy failed"
    fi
fi
if ! python3 -m pip --version >/dev/null 2>&1; then
    apt_update
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends python3-pip >/dev/null \
        || die "apt-get install python3-pip failed"
fi
for b in qemu-system-x86_64 cpio depmod modprobe xz; do
    command -v "$b" >/dev/null || [ -x "/sbin/$b" ] || [ -x "/usr/sbin/$b" ] \
        || die "'$b' still missing after install"
done
[ -x /bin/busybox ] || [ -x /usr/bin/busybox ] || die "busybox (static) missing after install"

# ---- 2. guest kernel --------------------------------------------------------
mkdir -p "$cache" || die "cannot create cache dir $cache"
kdir="$cache/kernel"
if [ -f "$kdir/.complete" ] && [ -f "$kdir/vmlinuz" ]; then
    log "kernel cached: $(cat "$kdir/.complete") in $kdir"
    exit 0
fi

find_kpkg() {
    apt-cache depends linux-image-amd64 2>/dev/null \
        | awk '/Depends: linux-image-[0-9]/ {print $2; exit}'
}
kpkg="$(find_kpkg || true)"
if [ -z "$kpkg" ]; then
    apt_update
    kpkg="$(find_kpkg || true)"
fi
[ -n "$kpkg" ] || die "could not resolve the kernel package linux-image-amd64 depends on (apt-cache depends linux-image-amd64)"
log "kernel package: $kpkg"

dl="$cache/dl"
mkdir -p "$dl"
deb="$(ls "$dl"/"${kpkg}"_*.deb 2>/dev/null | head -n1 || true)"
if [ -z "$deb" ]; then
    log "apt-get download $kpkg -> $dl"
    # apt-get download writes into the cwd; _apt may not be able to write there -> run as is
    (cd "$dl" && apt-get download -q "$kpkg" >/dev/null 2>"$dl/download.err") || {
        apt_update
        (cd "$dl" && apt-get download -q "$kpkg" >/dev/null 2>"$dl/download.err") \
            || die "apt-get download $kpkg failed: $(tail -n3 "$dl/download.err")"
    }
    deb="$(ls "$dl"/"${kpkg}"_*.deb 2>/dev/null | head -n1 || true)"
    [ -n "$deb" ] || die "apt-get download $kpkg produced no .deb in $dl"
fi

tmp="$kdir.tmp.$$"
rm -rf "$tmp"
mkdir -p "$tmp"
log "dpkg-deb -x $(basename "$deb") -> $kdir"
dpkg-deb -x "$deb" "$tmp/root" || { rm -rf "$tmp"; die "dpkg-deb -x $deb failed"; }
vmlinuz="$(ls "$tmp"/root/boot/vmlinuz-* 2>/dev/null | head -n1 || true)"
[ -n "$vmlinuz" ] || { rm -rf "$tmp"; die "no /boot/vmlinuz-* in $deb"; }
kver="${vmlinuz##*/vmlinuz-}"
[ -d "$tmp/root/lib/modules/$kver" ] || { rm -rf "$tmp"; die "no /lib/modules/$kver in $deb"; }
ln -s "root/boot/vmlinuz-$kver" "$tmp/vmlinuz"
ln -s "root/lib/modules/$kver" "$tmp/modules"
depmod_bin="$(command -v depmod || echo /sbin/depmod)"
log "depmod -b $tmp/root $kver"
"$depmod_bin" -b "$tmp/root" "$kver" || { rm -rf "$tmp"; die "depmod failed"; }
printf '%s\n' "$kver" >"$tmp/kver"
printf '%s %s\n' "$kpkg" "$kver" >"$tmp/.complete"
rm -rf "$kdir"
mv "$tmp" "$kdir"
log "kernel $kver ready in $kdir"
