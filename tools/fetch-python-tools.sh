#!/usr/bin/env bash
# Fetch the Python packages eatr's tests use as independent readers, without installing
# anything into the system Python (Debian's is externally managed).
#
#   tools/fetch-python-tools.sh [DIR]
#
# DIR defaults to $EATR_PYTHON_DIR, else $EATR_CACHE_DIR/python, else
# $XDG_CACHE_HOME/eatr/python, else ~/.cache/eatr/python; tests put it on PYTHONPATH.
# Today: `mcap` (the MCAP project's pure-Python reader; its lz4/zstd codecs are optional and
# eatr's recordings are uncompressed), pinned by version and sha256, and `pyarrow` (the Arrow
# project's Parquet reader, which checks eatr-dataset's LeRobot files), pinned by version, and by
# sha256 for the wheels listed below (a binary wheel per Python version and platform; others are
# taken by version only, with a warning). Idempotent: one marker file per package.
set -euo pipefail

CACHE="${EATR_CACHE_DIR:-${XDG_CACHE_HOME:+$XDG_CACHE_HOME/eatr}}"
CACHE="${CACHE:-$HOME/.cache/eatr}"
DIR="${1:-${EATR_PYTHON_DIR:-$CACHE/python}}"

MCAP_PKG="mcap==1.6.0"
MCAP_WHEEL="mcap-1.6.0-py3-none-any.whl"
MCAP_SHA256="7cd37fba2cf51d033f2139ca837d2ed3024dcec3cd9f8ecdf3d4d15930df6e17"

PYARROW_VERSION="26.0.1"
# sha256 of the pyarrow wheels checked so far (pip picks the one for this interpreter).
declare -A PYARROW_SHA256=(
    ["pyarrow-26.0.1-cp311-cp311-manylinux_2_28_x86_64.whl"]="39cb0f2418282c24bea6ceda77b03e5a8f0a5766b63a8bf194d4e2a2c423548c"
)

die() { echo "fetch-python-tools: error: $*" >&2; exit 1; }

need_pip() {
    command -v python3 >/dev/null || die "python3 is needed"
    python3 -m pip --version >/dev/null 2>&1 || die "pip is needed (apt-get install python3-pip)"
}

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

fetch_mcap() {
    if [[ -f "$DIR/.mcap-1.6.0" ]]; then
        echo "fetch-python-tools: mcap 1.6.0 present in $DIR"
        return
    fi
    need_pip
    python3 -m pip download -q --no-deps --only-binary=:all: "$MCAP_PKG" -d "$work/mcap-dl" \
        || die "pip download $MCAP_PKG failed (is PyPI reachable?)"
    got="$(sha256sum "$work/mcap-dl/$MCAP_WHEEL" | cut -d' ' -f1)"
    [[ "$got" == "$MCAP_SHA256" ]] || die "$MCAP_WHEEL has sha256 $got, expected $MCAP_SHA256"
    mkdir -p "$work/mcap-site"
    python3 -m zipfile -e "$work/mcap-dl/$MCAP_WHEEL" "$work/mcap-site" \
        || die "cannot unpack $MCAP_WHEEL"
    mkdir -p "$DIR"
    rm -rf "$DIR/mcap"
    mv "$work/mcap-site/mcap" "$DIR/mcap"
    touch "$DIR/.mcap-1.6.0"
    echo "fetch-python-tools: mcap 1.6.0 -> $DIR"
}

fetch_pyarrow() {
    # pyarrow is compiled: the marker names the interpreter it was installed for, so a DIR used
    # with another Python gets the matching wheel.
    command -v python3 >/dev/null || die "python3 is needed"
    local abi
    abi="$(python3 -c 'import sys; print(f"cp{sys.version_info[0]}{sys.version_info[1]}")')" \
        || die "cannot ask python3 for its version"
    local marker="$DIR/.pyarrow-$PYARROW_VERSION-$abi"
    if [[ -f "$marker" ]]; then
        echo "fetch-python-tools: pyarrow $PYARROW_VERSION ($abi) present in $DIR"
        return
    fi
    need_pip
    python3 -m pip download -q --no-deps --only-binary=:all: "pyarrow==$PYARROW_VERSION" \
        -d "$work/pyarrow-dl" \
        || die "pip download pyarrow==$PYARROW_VERSION failed (is PyPI reachable?)"
    local wheel
    wheel="$(cd "$work/pyarrow-dl" && ls pyarrow-"$PYARROW_VERSION"-*.whl 2>/dev/null | head -n1)"
    [[ -n "$wheel" ]] || die "pip download left no pyarrow $PYARROW_VERSION wheel"
    local want="${PYARROW_SHA256[$wheel]:-}"
    got="$(sha256sum "$work/pyarrow-dl/$wheel" | cut -d' ' -f1)"
    if [[ -n "$want" ]]; then
        [[ "$got" == "$want" ]] || die "$wheel has sha256 $got, expected $want"
    else
        echo "fetch-python-tools: warning: no pinned sha256 for $wheel (got $got); taken by version" >&2
    fi
    # pyarrow 26 has no required dependencies (numpy and pandas are optional).
    PIP_ROOT_USER_ACTION=ignore python3 -m pip install -q --no-deps --no-index \
        --target "$work/pyarrow-site" "$work/pyarrow-dl/$wheel" \
        || die "pip install --target of $wheel failed"
    mkdir -p "$DIR"
    rm -rf "$DIR/pyarrow" "$DIR"/pyarrow-*.dist-info "$DIR"/.pyarrow-*
    mv "$work/pyarrow-site/pyarrow" "$DIR/pyarrow"
    mv "$work/pyarrow-site/pyarrow-$PYARROW_VERSION.dist-info" "$DIR/"
    touch "$marker"
    echo "fetch-python-tools: pyarrow $PYARROW_VERSION ($abi) -> $DIR"
}

fetch_mcap
fetch_pyarrow
