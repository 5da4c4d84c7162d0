#!/usr/bin/env bash
# Fetch MuJoCo 3.17.0's shared library from PyPI and lay it out for eatr-sim.
#
#   export MUJOCO_DYNAMIC_LINK_DIR="$(tools/fetch-mujoco.sh)"
#
# Prints (on stdout, alone) the directory to use as MUJOCO_DYNAMIC_LINK_DIR:
#   $EATR_CACHE_DIR/mujoco/3.17.0, else $XDG_CACHE_HOME/eatr/mujoco/3.17.0,
#   else ~/.cache/eatr/mujoco/3.17.0
# holding libmujoco.so.3.17.0 (from the `mujoco==3.17.0` manylinux wheel: it needs only libc)
# and the libmujoco.so symlink the mujoco-rs build script looks for.
#
# Also installs what offscreen rendering needs at run time (Debian `libegl1`, `libgl1-mesa-dri`:
# EGL on Mesa's software rasteriser) when they are missing, as root or through sudo.
# Idempotent: a no-op (but for printing the directory) when everything is present. Nothing is
# downloaded from anywhere but PyPI (pip) and Debian (apt). x86_64 and aarch64: PyPI has
# wheels of the same version for both; the library inside is checked against its SHA-256.
set -euo pipefail

VERSION="3.17.0"
CACHE="${EATR_CACHE_DIR:-${XDG_CACHE_HOME:+$XDG_CACHE_HOME/eatr}}"
CACHE="${CACHE:-$HOME/.cache/eatr}"
DIR="$CACHE/mujoco/$VERSION"
LIB="libmujoco.so.$VERSION"

say() { echo "fetch-mujoco: $*" >&2; }
die() { echo "fetch-mujoco: error: $*" >&2; exit 1; }

# The wheel is fixed (python tag and platform), so the same file comes whatever python runs
# pip; the library is the same for every python tag of one platform.
case "$(uname -m)" in
    x86_64)
        PLATFORM="manylinux_2_28_x86_64"
        LIB_SHA256="23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad"
        ;;
    aarch64|arm64)
        PLATFORM="manylinux_2_28_aarch64"
        LIB_SHA256="e2edd0204fb9229f75f332a4fcd1a32345bb9f90651dc0fddfa20ec0670db789"
        ;;
    *) die "no MuJoCo wheel for $(uname -m) on PyPI (x86_64 and aarch64 only)" ;;
esac

# Installs the Debian packages given that are missing (as root or through sudo); $1 says why.
apt_install_missing() {
    local why="$1"; shift
    local missing=()
    for pkg in "$@"; do
        dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" \
            || missing+=("$pkg")
    done
    [[ ${#missing[@]} == 0 ]] && return 0
    command -v apt-get >/dev/null || die "missing ${missing[*]} ($why) and no apt-get: install them by hand"
    local sudo=()
    if [[ $(id -u) != 0 ]]; then
        command -v sudo >/dev/null || die "missing ${missing[*]}: run as root or install sudo (apt-get install ${missing[*]})"
        sudo=(sudo)
    fi
    say "installing ${missing[*]} ($why)"
    DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y "${missing[@]}" >&2 \
        || { "${sudo[@]}" apt-get update >&2 && DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y "${missing[@]}" >&2; } \
        || die "apt-get install ${missing[*]} failed"
}

if command -v dpkg-query >/dev/null; then
    # libEGL.so.1 (glvnd) and Mesa's EGL vendor + swrast driver: what glutin opens at run time.
    apt_install_missing "offscreen rendering through EGL" libegl1 libgl1-mesa-dri
else
    say "not a Debian system: make sure libEGL and Mesa's DRI drivers are installed"
fi

if [[ -f "$DIR/$LIB" && -L "$DIR/libmujoco.so" && "$(readlink "$DIR/libmujoco.so")" == "$LIB" ]]; then
    echo "$DIR"
    exit 0
fi

if ! python3 -m pip --version >/dev/null 2>&1 && command -v dpkg-query >/dev/null; then
    apt_install_missing "pip downloads the wheel from PyPI" python3 python3-pip
fi
command -v python3 >/dev/null || die "python3 not found (needed for pip)"
python3 -m pip --version >/dev/null 2>&1 || die "pip is not available (python3 -m pip)"

mkdir -p "$DIR"
TMP="$(mktemp -d "$DIR/.fetch-mujoco.XXXXXX")"
trap 'rm -rf "$TMP"' EXIT

say "downloading mujoco==$VERSION ($PLATFORM) from PyPI"
python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --platform "$PLATFORM" "mujoco==$VERSION" -d "$TMP" >&2 \
    || die "pip download mujoco==$VERSION failed"
WHEEL="$(ls "$TMP"/mujoco-"$VERSION"-*.whl 2>/dev/null | head -n1)"
[[ -n "$WHEEL" ]] || die "pip left no mujoco wheel in $TMP"

# A wheel is a zip; python's zipfile avoids needing unzip on a fresh machine.
python3 - "$WHEEL" "$TMP/$LIB" "mujoco/$LIB" <<'PY' || die "cannot extract mujoco/$LIB from the wheel"
import sys, zipfile
wheel, out, member = sys.argv[1:]
with zipfile.ZipFile(wheel) as z, open(out, "wb") as f:
    f.write(z.read(member))
PY
echo "$LIB_SHA256  $TMP/$LIB" | sha256sum --check --quiet >&2 \
    || die "the SHA-256 of $LIB from the wheel is not the expected one"
chmod 0755 "$TMP/$LIB"
mv -f "$TMP/$LIB" "$DIR/$LIB"
ln -sfn "$LIB" "$DIR/libmujoco.so"
say "MuJoCo $VERSION in $DIR"
echo "$DIR"
