#!/usr/bin/env bash
# Fetch the Python packages eatr's tests use as independent readers, without installing
# anything into the system Python (Debian's is externally managed).
#
#   tools/fetch-python-tools.sh [DIR]
#
# DIR defaults to $EATR_PYTHON_DIR, else $EATR_CACHE_DIR/python, else
# $XDG_CACHE_HOME/eatr/python, else ~/.cache/eatr/python; tests put it on PYTHONPATH.
# Today: `mcap` (the MCAP project's pure-Python reader; its lz4/zstd codecs are optional and
# eatr's recordings are uncompressed). Pinned by version and sha256; idempotent.
set -euo pipefail

CACHE="${EATR_CACHE_DIR:-${XDG_CACHE_HOME:+$XDG_CACHE_HOME/eatr}}"
CACHE="${CACHE:-$HOME/.cache/eatr}"
DIR="${1:-${EATR_PYTHON_DIR:-$CACHE/python}}"

MCAP_PKG="mcap==1.6.0"
MCAP_WHEEL="mcap-1.6.0-py3-none-any.whl"
MCAP_SHA256="7cd37fba2cf51d033f2139ca837d2ed3024dcec3cd9f8ecdf3d4d15930df6e17"

die() { echo "fetch-python-tools: error: $*" >&2; exit 1; }

if [[ -f "$DIR/.mcap-1.6.0" ]]; then
    echo "fetch-python-tools: mcap 1.6.0 present in $DIR"
    exit 0
fi
command -v python3 >/dev/null || die "python3 is needed"
python3 -m pip --version >/dev/null 2>&1 || die "pip is needed (apt-get install python3-pip)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m pip download -q --no-deps --only-binary=:all: "$MCAP_PKG" -d "$work" \
    || die "pip download $MCAP_PKG failed (is PyPI reachable?)"
got="$(sha256sum "$work/$MCAP_WHEEL" | cut -d' ' -f1)"
[[ "$got" == "$MCAP_SHA256" ]] || die "$MCAP_WHEEL has sha256 $got, expected $MCAP_SHA256"
mkdir -p "$work/site"
python3 -m zipfile -e "$work/$MCAP_WHEEL" "$work/site" || die "cannot unpack $MCAP_WHEEL"
mkdir -p "$DIR"
rm -rf "$DIR/mcap"
mv "$work/site/mcap" "$DIR/mcap"
touch "$DIR/.mcap-1.6.0"
echo "fetch-python-tools: mcap 1.6.0 -> $DIR"
