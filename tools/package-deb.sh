#!/usr/bin/env bash
# The Debian package of eatr for a robot computer:
#
#   tools/package-deb.sh [--arch amd64|arm64] [--deb-version V] [--no-build]
#
# writes target/debian/eatr_<version>_<arch>.deb: eatrd, eatrctl and eatr-task-monitor in
# /usr/bin, the systemd units and eatr.target in /lib/systemd/system (not enabled: an operator
# starts a motion stack), the default config as the conffile /etc/eatr/eatr.toml, the eatr user
# and group (postinst), the tmpfiles rule for iceoryx2, the docs in /usr/share/doc/eatr.
#
# amd64 is built with the MuJoCo world (`eatrd up --sim`): its library, libmujoco.so.3.17.0 from
# the PyPI wheel (tools/fetch-mujoco.sh), goes to /usr/lib/eatr, the binaries' run path. arm64 is
# cross-built (tests/aarch64.sh's toolchain) without it: there `--sim` offers only the
# first-order engine (docs/deploy.md). Installs what it needs when missing: cargo-deb (pinned),
# patchelf, dpkg-dev, and for arm64 the cross toolchain.
set -euo pipefail
cd "$(dirname "$0")/.."

CARGO_DEB_VERSION=3.8.0
arch=amd64
version=""
build=1
while [[ $# -gt 0 ]]; do
    case "$1" in
        --arch) arch="${2:-}"; shift 2 ;;
        --deb-version) version="${2:-}"; shift 2 ;;
        --no-build) build=0; shift ;;
        -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
        *) echo "package-deb: unknown option $1 (see --help)" >&2; exit 2 ;;
    esac
done
say() { echo "package-deb: $*" >&2; }
die() { echo "package-deb: error: $*" >&2; exit 1; }

sudo=()
[[ $(id -u) != 0 ]] && sudo=(sudo)
need_pkgs=()
for p in patchelf dpkg-dev; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need_pkgs+=("$p")
done
if [[ ${#need_pkgs[@]} -gt 0 ]]; then
    say "installing ${need_pkgs[*]}"
    DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -q --no-install-recommends "${need_pkgs[@]}" >&2 \
        || { "${sudo[@]}" apt-get update -q >&2 \
             && DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -q --no-install-recommends "${need_pkgs[@]}" >&2; } \
        || die "apt-get install ${need_pkgs[*]} failed"
fi
if ! cargo deb --version 2>/dev/null | grep -q "$CARGO_DEB_VERSION"; then
    say "installing cargo-deb $CARGO_DEB_VERSION"
    cargo install cargo-deb --version "$CARGO_DEB_VERSION" --locked --quiet \
        || die "cargo install cargo-deb failed"
fi

bins=(eatrd eatrctl eatr-task-monitor)
# Outside target/: cargo-deb treats asset paths under target/ as its own build outputs.
stage=.deb-stage
rm -rf "$stage"
mkdir -p "$stage/bin" "$stage/lib" target/debian
deb_args=(-p eatr-daemon --no-build --no-strip)
case "$arch" in
    amd64)
        [[ $(uname -m) == x86_64 ]] || die "--arch amd64 builds on an x86_64 machine"
        MUJOCO_DYNAMIC_LINK_DIR="$(tools/fetch-mujoco.sh)"
        export MUJOCO_DYNAMIC_LINK_DIR
        if [[ $build == 1 ]]; then
            # The same feature selection as tests/run-all.sh: nothing is built twice.
            cargo build --workspace --release --features eatr-sim/mujoco --bins >&2
        fi
        bindir=target/release
        cp "$MUJOCO_DYNAMIC_LINK_DIR/libmujoco.so.3.17.0" "$stage/lib/"
        deb_args+=(--variant mujoco)
        ;;
    arm64)
        if [[ $build == 1 ]]; then
            tests/aarch64.sh --build-only
        fi
        bindir=target/aarch64/aarch64-unknown-linux-gnu/release
        deb_args+=(--target aarch64-unknown-linux-gnu)
        export CARGO_TARGET_DIR=target/aarch64
        ;;
    *) die "--arch must be amd64 or arm64, got ${arch:-nothing}" ;;
esac
strip_tool=(strip --strip-unneeded)
[[ $arch == arm64 ]] && strip_tool=(aarch64-linux-gnu-strip --strip-unneeded)
for b in "${bins[@]}"; do
    [[ -x "$bindir/$b" ]] || die "$bindir/$b is missing (run without --no-build)"
    cp "$bindir/$b" "$stage/bin/$b"
    # The build machine's MuJoCo directory is no path for a robot: the package's own library
    # directory, or none (arm64 links no MuJoCo).
    if readelf -d "$stage/bin/$b" | grep -q 'libmujoco'; then
        patchelf --set-rpath /usr/lib/eatr "$stage/bin/$b"
    else
        patchelf --remove-rpath "$stage/bin/$b"
    fi
    # Debug information stays in the build tree (the release profile keeps it for profiling).
    "${strip_tool[@]}" "$stage/bin/$b"
done
for lib in "$stage"/lib/*.so*; do
    [[ -e $lib ]] && "${strip_tool[@]}" "$lib"
done

pkg_version="${version:-$(cargo metadata --no-deps --format-version 1 \
    | python3 -c 'import json,sys; print(next(p["version"] for p in json.load(sys.stdin)["packages"] if p["name"]=="eatr-daemon"))')}"
out="target/debian/eatr_${pkg_version}_${arch}.deb"
# cargo-deb clears older packages of the same name from target/debian whatever its output:
# keep the others aside meanwhile, and write into a directory of this run's own.
tmp_out="$stage/out"
kept="$stage/kept"
mkdir -p "$tmp_out" "$kept"
find target/debian -maxdepth 1 -name '*.deb' -exec mv {} "$kept/" \;
cargo deb "${deb_args[@]}" --deb-version "$pkg_version" --output "$tmp_out/" >&2 \
    || { mv "$kept"/*.deb target/debian/ 2>/dev/null || true; die "cargo deb failed"; }
find "$kept" -maxdepth 1 -name '*.deb' -exec mv {} target/debian/ \;
built=("$tmp_out"/*.deb)
[[ ${#built[@]} == 1 && -s ${built[0]} ]] || die "cargo deb left no package in $tmp_out"
mv "${built[0]}" "$out"
say "wrote $out"
echo "$out"
