#!/usr/bin/env bash
# daemon/systemd/install.sh — install eatr from a source checkout (run as root from the repo).
# The Debian package (tools/package-deb.sh) is the usual way; this is for a machine without dpkg.
#
#   cargo build --release --workspace
#   sudo daemon/systemd/install.sh [--prefix /usr/local] [--config FILE] [--no-enable]
#
# Installs eatrd and eatrctl to PREFIX/bin, the config to /etc/eatr/eatr.toml (an existing one
# is kept), the units and eatr.target to /etc/systemd/system (ExecStart pointing at PREFIX),
# the tmpfiles rule for /tmp/iceoryx2, docs/deploy.md, docs/can.md and docs/operations.md to
# PREFIX/share/doc/eatr, and creates the system user `eatr` (groups video and dialout when they
# exist). Then reloads systemd and enables eatr.target (unless --no-enable). See docs/deploy.md.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
prefix=/usr/local
config="$repo/config/humanoid-33dof.toml"
enable=1
while [[ $# -gt 0 ]]; do
    case "$1" in
        --prefix) prefix="$2"; shift 2 ;;
        --config) config="$2"; shift 2 ;;
        --no-enable) enable=0; shift ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        *) echo "install: unknown option $1 (see --help)" >&2; exit 2 ;;
    esac
done
[[ $(id -u) == 0 ]] || { echo "install: run as root (sudo $0)" >&2; exit 2; }
for bin in eatrd eatrctl; do
    [[ -x "$repo/target/release/$bin" ]] || {
        echo "install: $repo/target/release/$bin is missing; run cargo build --release --workspace first" >&2
        exit 2
    }
done
"$repo/target/release/eatrd" check-config "$config" >/dev/null || {
    echo "install: $config does not pass eatrd check-config; fix it first" >&2
    exit 2
}

install -d "$prefix/bin" /etc/eatr "$prefix/share/doc/eatr" /etc/systemd/system /usr/lib/tmpfiles.d
install -m 0755 "$repo/target/release/eatrd" "$repo/target/release/eatrctl" "$prefix/bin/"
if [[ -e /etc/eatr/eatr.toml ]]; then
    echo "install: keeping the existing /etc/eatr/eatr.toml"
else
    install -m 0644 "$config" /etc/eatr/eatr.toml
fi
install -m 0644 "$repo/docs/deploy.md" "$repo/docs/can.md" "$repo/docs/operations.md" "$repo/docs/remote.md" "$prefix/share/doc/eatr/"
for unit in "$here"/eatr-*.service "$here"/eatr.target; do
    sed -e "s#/usr/bin/eatrd#$prefix/bin/eatrd#" \
        -e "s#/usr/share/doc/eatr#$prefix/share/doc/eatr#" \
        "$unit" >"/etc/systemd/system/$(basename "$unit")"
    chmod 0644 "/etc/systemd/system/$(basename "$unit")"
done
install -m 0644 "$here/eatr-tmpfiles.conf" /usr/lib/tmpfiles.d/eatr.conf

if ! id eatr >/dev/null 2>&1; then
    useradd --system --no-create-home --home-dir /nonexistent --shell /usr/sbin/nologin eatr
    echo "install: created system user eatr"
fi
for group in video dialout; do
    getent group "$group" >/dev/null && usermod -a -G "$group" eatr
done

if command -v systemctl >/dev/null && [[ -d /run/systemd/system ]]; then
    systemd-tmpfiles --create /usr/lib/tmpfiles.d/eatr.conf
    systemctl daemon-reload
    if [[ $enable == 1 ]]; then
        systemctl enable eatr.target
        echo "install: enabled eatr.target; start it with: systemctl start eatr.target"
    fi
else
    echo "install: systemd is not running here; units installed, nothing enabled"
fi
