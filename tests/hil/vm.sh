#!/usr/bin/env bash
# tests/hil/vm.sh — run a host command inside a throw-away qemu VM (TCG) that boots
# Debian's stock kernel, so tests get real kernel SocketCAN (vcan) and V4L2 (vivid).
#
#   tests/hil/vm.sh [options] -- COMMAND [ARG...]
#
# The guest sees the host's whole root filesystem read-only (9p) and chroots into it,
# so host-built binaries run unchanged at their host paths. See tests/hil/README.md.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
cache="${EATR_HIL_CACHE:-$repo/target/hil}"
prog="hil-vm"

log() { printf '%s: %s\n' "$prog" "$*" >&2; }
die() { printf '%s: ERROR: %s\n' "$prog" "$*" >&2; exit 125; }

usage() {
    cat >&2 <<'EOF'
usage: tests/hil/vm.sh [options] -- COMMAND [ARG...]

options:
  --timeout S        kill the VM after S seconds (whole run, boot included; default 600) -> exit 124
  --smp N            guest vCPUs (default 2)
  --mem MB           guest memory in MiB (default 2048)
  --modules "M ..."  kernel modules to load, dependencies resolved automatically
                     (default "vcan", which also loads can + can_raw; the list replaces
                     the default, e.g. --modules "vcan vivid"; add can_bcm, can_isotp... as needed)
  --modopt "M ARGS"  module parameters, e.g. --modopt "vivid n_devs=1 node_types=0x1" (repeatable)
  --vcan N           number of vcan interfaces vcan0..vcan(N-1) to create when vcan is loaded (default 4)
  --env NAME=VALUE   extra environment variable for COMMAND (repeatable)
  --cwd DIR          working directory of COMMAND (default: the repo root)
  -v, --verbose      full kernel log on the console
  -h, --help         this help

environment:
  EATR_HIL_CACHE     cache dir (kernel, initramfs; default <repo>/target/hil)
  EATR_HIL_RESULTS   where files written to $EATR_HIL_OUT are copied (default <cache>/results,
                     emptied at each run; a directory you name is merged into, not emptied)
  EATR_HIL_ACCEL     qemu accelerator (default tcg; kvm only where nested KVM really works)
  EATR_HIL_ROOT_CACHE  9p cache mode of the read-only host root (default loose)
  EATR_HIL_KEEP=1    keep the per-run share dir (console log, control files)

inside the VM COMMAND gets: EATR_HIL_VM=1, EATR_HIL_OUT=/run/eatr-hil/out (writable), HOME=/tmp,
tmpfs /tmp /dev/shm /run, devtmpfs /dev, loopback up, vcan0..3 up (with vcan).
exit status: COMMAND's; 124 on timeout; 125 when the VM failed to boot or run COMMAND.
EOF
}

# ---- arguments --------------------------------------------------------------
timeout_s=600
smp=2
mem=2048
modules="vcan"
modopts=()
nvcan=4
extra_env=()
cwd="$repo"
verbose=0
is_uint() { [[ "$1" =~ ^[0-9]+$ ]]; }
while [ $# -gt 0 ]; do
    case "$1" in
        --timeout) [ $# -ge 2 ] && is_uint "$2" || { usage; die "--timeout needs seconds"; }; timeout_s="$2"; shift 2 ;;
        --smp) [ $# -ge 2 ] && is_uint "$2" && [ "$2" -ge 1 ] || { usage; die "--smp needs a count"; }; smp="$2"; shift 2 ;;
        --mem) [ $# -ge 2 ] && is_uint "$2" && [ "$2" -ge 256 ] || { usage; die "--mem needs MiB (>= 256)"; }; mem="$2"; shift 2 ;;
        --modules) [ $# -ge 2 ] || { usage; die "--modules needs a list"; }; modules="$2"; shift 2 ;;
        --modopt) [ $# -ge 2 ] || { usage; die "--modopt needs 'MODULE ARGS'"; }; modopts+=("$2"); shift 2 ;;
        --vcan) [ $# -ge 2 ] && is_uint "$2" || { usage; die "--vcan needs a count"; }; nvcan="$2"; shift 2 ;;
        --env) [ $# -ge 2 ] && [[ "$2" =~ ^[A-Za-z_][A-Za-z0-9_]*= ]] || { usage; die "--env needs NAME=VALUE"; }; extra_env+=("$2"); shift 2 ;;
        --cwd) [ $# -ge 2 ] || { usage; die "--cwd needs a dir"; }; cwd="$(cd "$2" && pwd)" || die "--cwd $2: no such dir"; shift 2 ;;
        -v|--verbose) verbose=1; shift ;;
        -h|--help) usage; exit 0 ;;
        --) shift; break ;;
        *) usage; die "unknown option '$1' (put the command after --)" ;;
    esac
done
[ $# -gt 0 ] || { usage; die "no COMMAND given (tests/hil/vm.sh [options] -- COMMAND...)"; }
results="${EATR_HIL_RESULTS:-$cache/results}"
results_default=0
[ -n "${EATR_HIL_RESULTS:-}" ] || results_default=1
accel="${EATR_HIL_ACCEL:-tcg}"

t0=$(date +%s.%N)

# ---- host prerequisites -------------------------------------------------------
kdir="$cache/kernel"
need_setup=0
[ -f "$kdir/.complete" ] || need_setup=1
for b in qemu-system-x86_64 cpio gzip; do command -v "$b" >/dev/null || need_setup=1; done
[ -x /bin/busybox ] || need_setup=1
{ command -v modprobe >/dev/null || [ -x /sbin/modprobe ]; } || need_setup=1
if [ "$need_setup" = 1 ]; then
    log "kernel cache or host tools missing -> running tests/hil/setup.sh"
    EATR_HIL_CACHE="$cache" "$here/setup.sh" >&2 || die "tests/hil/setup.sh failed; fix the error above and re-run"
fi
kver="$(cat "$kdir/kver")"
kroot="$kdir/root"
vmlinuz="$kdir/vmlinuz"
[ -f "$vmlinuz" ] || die "no kernel image at $vmlinuz; delete $kdir and re-run tests/hil/setup.sh"
modprobe_bin="$(command -v modprobe || echo /sbin/modprobe)"
busybox=/bin/busybox

# ---- module order (resolved on the host) ------------------------------------
# prints the .ko paths modprobe would insmod for module $1, dependencies first
show_deps() {
    local out
    out="$("$modprobe_bin" -d "$kroot" -S "$kver" --show-depends "$1" 2>&1)" \
        || die "kernel $kver has no module '$1' ($out)"
    printf '%s\n' "$out" | awk '$1 == "insmod" {print $2}'
}
declare -A seen=()
base_kos=()
extra_kos=()
add_mod() { # $1 = list name, $2 = module
    local ko deps
    deps="$(show_deps "$2")" || exit 125
    while IFS= read -r ko; do
        [ -n "$ko" ] || continue
        [ -z "${seen[$ko]:-}" ] || continue
        seen[$ko]=1
        eval "$1+=(\"\$ko\")"
    done <<<"$deps"
}
# virtio transport + 9p fs; 9p itself does not depend on the virtio transport, so name both
for m in virtio_pci 9pnet_virtio 9p; do add_mod base_kos "$m"; done
has_vcan=0
for m in $modules; do
    add_mod extra_kos "$m"
    if [ "${m//-/_}" = vcan ]; then
        # vcan only needs can-dev; sockets (cansend/candump, socketcan crates) need can + can-raw
        has_vcan=1
        add_mod extra_kos can
        add_mod extra_kos can_raw
    fi
done

# module name as the kernel sees it (file name without .ko*, '-' -> '_')
modname() { local b="${1##*/}"; b="${b%%.ko*}"; printf '%s' "${b//-/_}"; }
declare -A modparam=()
for o in "${modopts[@]}"; do
    n="${o%% *}"; a=""
    [ "$n" = "$o" ] || a="${o#* }"
    modparam[${n//-/_}]="$a"
done
for n in "${!modparam[@]}"; do
    found=0
    for ko in "${extra_kos[@]}"; do [ "$(modname "$ko")" = "$n" ] && found=1; done
    [ "$found" = 1 ] || die "--modopt for '$n' but '$n' is not among the loaded modules (--modules \"$modules\")"
done

# ---- initramfs (cached by content hash) ---------------------------------------
read -r -d '' init_script <<'INIT' || true
#!/bin/busybox sh
# /init of the eatr HIL initramfs (generated by tests/hil/vm.sh)
/bin/busybox --install -s
export PATH=/bin:/sbin:/usr/bin:/usr/sbin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1
stty -onlcr 2>/dev/null
say() { echo "hil-init: $*"; }
fatal() { echo "hil-init: FATAL: $*"; dmesg | tail -n 30; sync; poweroff -f; reboot -f; exit 1; }
say "kernel $(uname -r) up after $(cut -d' ' -f1 /proc/uptime)s"
while read -r ko; do
    insmod "/lib/modules/$ko" || fatal "insmod $ko failed"
done </lib/modules/base.order
p9="trans=virtio,version=9p2000.L,msize=512000"
H=/host
# hil_rootcache comes from the kernel command line (unknown k=v params become init's env)
mount -t 9p -o "$p9,cache=${hil_rootcache:-loose},ro" hostroot $H || fatal "mounting the host root (9p tag hostroot) failed"
# un-submounted view of the host root, to re-expose host paths under /tmp or /run below
mkdir -p /orig && mount --bind $H /orig || fatal "bind mount of $H"
mount -t proc proc $H/proc || fatal "mount $H/proc"
mount -t sysfs sysfs $H/sys || fatal "mount $H/sys"
mount -t devtmpfs devtmpfs $H/dev || fatal "mount $H/dev"
mkdir -p $H/dev/pts $H/dev/shm $H/dev/mqueue
mount -t devpts -o gid=5,mode=620,ptmxmode=666 devpts $H/dev/pts
mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs $H/dev/shm || fatal "mount $H/dev/shm"
mount -t mqueue mqueue $H/dev/mqueue 2>/dev/null
mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs $H/tmp || fatal "mount $H/tmp"
mount -t tmpfs -o mode=755,nosuid,nodev tmpfs $H/run || fatal "mount $H/run"
S=$H/run/eatr-hil
mkdir -p $S
mount -t 9p -o "$p9" hilshare $S || fatal "mounting the results share (9p tag hilshare) failed"
C=$S/ctl
[ -f $C/cmd.sh ] || fatal "no $C/cmd.sh in the share"
# host dirs (repo, cwd) that live under /tmp, /run or /dev/shm would be hidden by the tmpfs mounts
while read -r d; do
    [ -n "$d" ] || continue
    mkdir -p "$H$d" && mount --bind "/orig$d" "$H$d" || fatal "cannot re-expose host dir $d"
done <$C/binds
while read -r ko args; do
    [ -n "$ko" ] || continue
    # shellcheck disable=SC2086
    insmod "/lib/modules/$ko" $args || fatal "insmod $ko $args failed"
done <$C/insmod.list
ip link set lo up
n=$(cat $C/vcan 2>/dev/null || echo 0)
i=0
while [ "$i" -lt "$n" ]; do
    { ip link add dev vcan$i type vcan 2>/dev/null || chroot $H ip link add dev vcan$i type vcan; } \
        || fatal "ip link add dev vcan$i type vcan failed"
    ip link set up vcan$i || fatal "ip link set up vcan$i failed"
    i=$((i + 1))
done
cut -d' ' -f1 /proc/uptime >$C/t_start
say "running command (boot took $(cat $C/t_start)s)"
chroot $H /bin/bash /run/eatr-hil/ctl/cmd.sh </dev/null
rc=$?
cut -d' ' -f1 /proc/uptime >$C/t_end
dmesg >$C/dmesg 2>/dev/null
echo $rc >$C/rc.tmp && mv $C/rc.tmp $C/rc
say "command exited with $rc"
sync
umount $S 2>/dev/null
poweroff -f
reboot -f
INIT

ird_dir="$cache/initramfs"
mkdir -p "$ird_dir"
key="$(
    {
        printf '%s\n' "$init_script" "$kver"
        sha256sum "$busybox"
        for ko in "${base_kos[@]}" "${extra_kos[@]}"; do stat -c '%n %s %Y' "$ko"; done
    } | sha256sum | cut -c1-16
)"
initrd="$ird_dir/initrd-$key.cpio.gz"
if [ ! -s "$initrd" ]; then
    log "building initramfs $initrd (kernel $kver, modules: virtio/9p + $modules)"
    stage="$(mktemp -d "$ird_dir/stage.XXXXXX")"
    trap 'rm -rf "$stage"' EXIT
    mkdir -p "$stage"/{bin,sbin,usr/bin,usr/sbin,proc,sys,dev,host,lib/modules,tmp}
    cp "$busybox" "$stage/bin/busybox"
    printf '%s\n' "$init_script" >"$stage/init"
    chmod 755 "$stage/init"
    [ "$(id -u)" != 0 ] || mknod -m 600 "$stage/dev/console" c 5 1
    put_ko() { # copies $1 into the stage, decompressed; prints its name there
        local ko="$1" name
        name="$(basename "$ko")"
        case "$ko" in
            *.ko.xz) name="${name%.xz}"; xz -dc "$ko" >"$stage/lib/modules/$name" ;;
            *.ko.zst) name="${name%.zst}"; zstd -qdc "$ko" >"$stage/lib/modules/$name" ;;
            *.ko.gz) name="${name%.gz}"; gzip -dc "$ko" >"$stage/lib/modules/$name" ;;
            *) cp "$ko" "$stage/lib/modules/$name" ;;
        esac || die "cannot unpack module $ko"
        printf '%s\n' "$name"
    }
    : >"$stage/lib/modules/base.order"
    for ko in "${base_kos[@]}"; do put_ko "$ko" >>"$stage/lib/modules/base.order"; done
    for ko in "${extra_kos[@]}"; do put_ko "$ko" >/dev/null; done
    tmp_ird="$(mktemp "$ird_dir/.initrd.XXXXXX")"
    (cd "$stage" && find . | LC_ALL=C sort | cpio -o -H newc --quiet -R 0:0 | gzip -1) >"$tmp_ird" \
        || { rm -f "$tmp_ird"; die "cpio/gzip of the initramfs failed"; }
    mv -f "$tmp_ird" "$initrd"
    rm -rf "$stage"
    trap - EXIT
fi

# ---- per-run share -------------------------------------------------------------
mkdir -p "$cache/runs"
# run dirs of failed runs are kept for inspection; drop those older than a day
find "$cache/runs" -mindepth 1 -maxdepth 1 -name 'run.*' -mmin +1440 -exec rm -rf {} + 2>/dev/null || true
run="$(mktemp -d "$cache/runs/run.XXXXXX")"
share="$run/share"
mkdir -p "$share/ctl" "$share/out"
chmod 777 "$share/out"
console="$run/console.log"
cleanup() {
    if [ "${EATR_HIL_KEEP:-0}" = 1 ]; then
        log "kept run dir $run"
    else
        cp -f "$console" "$cache/last-console.log" 2>/dev/null || true
        cp -f "$share/ctl/dmesg" "$cache/last-dmesg.log" 2>/dev/null || true
        rm -rf "$run"
    fi
}
trap cleanup EXIT

{
    for ko in "${extra_kos[@]}"; do
        name="$(basename "$ko")"; name="${name%.xz}"; name="${name%.zst}"; name="${name%.gz}"
        printf '%s %s\n' "$name" "${modparam[$(modname "$ko")]:-}"
    done
} >"$share/ctl/insmod.list"
: >"$share/ctl/binds"
for d in "$repo" "$cwd"; do
    case "$d" in
        /tmp/*|/run/*|/dev/shm/*) printf '%s\n' "$d" >>"$share/ctl/binds" ;;
        /tmp|/run|/dev/shm|/dev/*|/proc/*|/sys/*) die "'$d' cannot be used from inside the VM (hidden by the guest's own mounts)" ;;
    esac
done
if [ "$has_vcan" = 1 ]; then echo "$nvcan" >"$share/ctl/vcan"; else echo 0 >"$share/ctl/vcan"; fi

envs=(
    "PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
    "HOME=/tmp" "TERM=dumb" "LANG=C.UTF-8" "USER=root" "LOGNAME=root"
    "EATR_HIL_VM=1" "EATR_HIL_OUT=/run/eatr-hil/out"
)
for v in RUST_LOG RUST_BACKTRACE; do [ -z "${!v:-}" ] || envs+=("$v=${!v}"); done
envs+=("${extra_env[@]}")
{
    echo '#!/bin/bash'
    printf 'cd -- %q || { echo "hil-vm: cannot cd to %q in the VM" >&2; exit 126; }\n' "$cwd" "$cwd"
    printf 'exec env -i --'
    printf ' %q' "${envs[@]}" "$@"
    printf '\n'
} >"$share/ctl/cmd.sh"

# ---- boot ------------------------------------------------------------------------
root_cache="${EATR_HIL_ROOT_CACHE:-loose}"
case "$root_cache" in loose|none|fscache|mmap) ;; *) die "EATR_HIL_ROOT_CACHE must be loose, none, fscache or mmap" ;; esac
append="console=ttyS0 panic=-1 mitigations=off rdinit=/init hil_rootcache=$root_cache"
[ "$verbose" = 1 ] || append="$append quiet loglevel=3"
qemu=(
    qemu-system-x86_64
    -accel "$accel" -cpu max -smp "$smp" -m "$mem"
    -nodefaults -no-user-config -display none -monitor none -serial stdio
    -no-reboot
    -kernel "$vmlinuz" -initrd "$initrd" -append "$append"
    -virtfs "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap"
    -virtfs "local,path=$share,mount_tag=hilshare,security_model=none"
)
log "booting kernel $kver (accel=$accel smp=$smp mem=${mem}M timeout=${timeout_s}s modules: $modules)"
t_boot=$(date +%s.%N)
set +e
timeout -k 10 "$timeout_s" "${qemu[@]}" </dev/null 2>&1 | tee -p "$console"
qrc=${PIPESTATUS[0]}
set -e
t_done=$(date +%s.%N)

# ---- results -----------------------------------------------------------------------
if [ "$results_default" = 1 ]; then rm -rf "$results"; fi
mkdir -p "$results"
cp -a "$share/out/." "$results/" 2>/dev/null || log "warning: copying results to $results failed"

timing() {
    local ts te
    ts="$(cat "$share/ctl/t_start" 2>/dev/null || echo '?')"
    te="$(cat "$share/ctl/t_end" 2>/dev/null || echo '?')"
    log "$(awk -v a="$t0" -v b="$t_boot" -v c="$t_done" -v ts="$ts" -v te="$te" 'BEGIN {
        printf "timing: prep %.1fs, guest boot %ss (kernel uptime at command start), command %s, vm wall %.1fs",
            b - a, ts, (te == "?" || ts == "?") ? "?" : sprintf("%.1fs", te - ts), c - b }')"
}
if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
    timing
    log "TIMEOUT: the VM did not finish within ${timeout_s}s (--timeout); results so far are in $results"
    EATR_HIL_KEEP=1
    exit 124
fi
if [ ! -f "$share/ctl/rc" ]; then
    log "VM FAILED: no exit code from the guest (qemu exit $qrc)."
    if grep -qE 'hil-init: FATAL|Kernel panic|^qemu-system' "$console"; then
        log "errors on the console:"
        grep -E 'hil-init: FATAL|Kernel panic|^qemu-system' "$console" | sed 's/^/    | /' >&2
    fi
    log "last console lines:"
    tail -n 15 "$console" | sed 's/^/    | /' >&2
    if [ -f "$share/ctl/t_start" ]; then
        log "the command started but the guest died before it returned (kernel panic / OOM?); try --mem or -v"
    else
        log "the guest did not get to the command; re-run with -v for the full kernel log"
    fi
    EATR_HIL_KEEP=1
    exit 125
fi
rc="$(cat "$share/ctl/rc")"
timing
log "command exit status $rc; results in $results"
exit "$rc"
