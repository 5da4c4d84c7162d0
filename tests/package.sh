#!/usr/bin/env bash
# tests/package.sh — the Debian packages: builds amd64 and arm64 (tools/package-deb.sh), then on
# this machine installs the amd64 one, verifies the installed units with `systemd-analyze
# verify`, checks the binaries run from /usr/bin and find their library, edits the conffile,
# upgrades to a newer build of the package, removes it and installs it again — the edited
# config survives each step — and finally purges it (the machine is left as it was). Runs
# lintian on both packages and fails on any tag not explained in tests/lintian-expected.txt.
#
# Needs root (dpkg -i). Installs lintian when missing.
set -euo pipefail
cd "$(dirname "$0")/.."

say() { echo "package: $*" >&2; }
die() { echo "package: FAILED: $*" >&2; exit 1; }
[[ $(id -u) == 0 ]] || die "run as root (dpkg -i)"
command -v lintian >/dev/null || {
    say "installing lintian"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends lintian >/dev/null \
        || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends lintian >/dev/null; } \
        || die "apt-get install lintian failed"
}

version=$(cargo metadata --no-deps --format-version 1 \
    | python3 -c 'import json,sys; print(next(p["version"] for p in json.load(sys.stdin)["packages"] if p["name"]=="eatr-daemon"))')
amd64=$(tools/package-deb.sh --arch amd64 --no-build)
arm64=$(tools/package-deb.sh --arch arm64 --no-build)
newer=$(tools/package-deb.sh --arch amd64 --no-build --deb-version "${version}+upgrade1")
for deb in "$amd64" "$arm64" "$newer"; do [[ -s $deb ]] || die "$deb was not written"; done
[[ $(dpkg-deb -f "$arm64" Architecture) == arm64 ]] || die "$arm64 is not arm64"
[[ $(dpkg-deb -f "$amd64" Architecture) == amd64 ]] || die "$amd64 is not amd64"
dpkg-deb -c "$arm64" | grep -q 'usr/bin/eatrd' || die "no eatrd in $arm64"

if dpkg-query -W eatr >/dev/null 2>&1; then
    die "an eatr package is installed on this machine already: this test would change it"
fi
cleanup() { dpkg --purge eatr >/dev/null 2>&1 || true; }
trap cleanup EXIT

say "install $amd64"
dpkg -i "$amd64" >/dev/null
for b in eatrd eatrctl eatr-task-monitor; do
    [[ -x /usr/bin/$b ]] || die "/usr/bin/$b missing"
done
/usr/bin/eatrd --version >/dev/null || die "/usr/bin/eatrd does not start (its library?)"
/usr/bin/eatrctl --version >/dev/null || die "/usr/bin/eatrctl does not start"
readelf -d /usr/bin/eatrd | grep -q 'RUNPATH.*\[/usr/lib/eatr\]' || die "eatrd's run path is not /usr/lib/eatr"
[[ -f /usr/lib/eatr/libmujoco.so.3.17.0 ]] || die "libmujoco is not in /usr/lib/eatr"
getent passwd eatr >/dev/null || die "no eatr user"
getent group eatr >/dev/null || die "no eatr group"
dpkg-query -W -f='${Conffiles}\n' eatr | grep -q '/etc/eatr/eatr.toml' || die "/etc/eatr/eatr.toml is not a conffile"
/usr/bin/eatrd check-config /etc/eatr/eatr.toml --sim >/dev/null || die "the installed config does not pass check-config --sim"
grep -q '^ExecStart=/usr/bin/eatrd ' /lib/systemd/system/eatr-executor.service || die "units do not start /usr/bin/eatrd"
systemctl is-enabled eatr.target >/dev/null 2>&1 && die "installing enabled eatr.target (it must not start a robot)"
verify=$(systemd-analyze verify --man=no /lib/systemd/system/eatr-*.service /lib/systemd/system/eatr.target 2>&1) \
    || die "systemd-analyze verify: $verify"
[[ -z $verify ]] || die "systemd-analyze verify warned: $verify"

say "edit the config, upgrade to $newer"
sed -i 's/^rate_hz = 10.0 *$/rate_hz = 10.0  # edited by tests\/package.sh/' /etc/eatr/eatr.toml
grep -q 'edited by tests/package.sh' /etc/eatr/eatr.toml || die "the edit did not apply"
DEBIAN_FRONTEND=noninteractive dpkg -i --force-confold "$newer" >/dev/null
[[ $(dpkg-query -W -f='${Version}' eatr) == "${version}+upgrade1" ]] || die "the upgrade did not install"
grep -q 'edited by tests/package.sh' /etc/eatr/eatr.toml || die "the upgrade lost the edited config"

say "remove, then install again"
dpkg -r eatr >/dev/null
[[ ! -e /usr/bin/eatrd ]] || die "remove left /usr/bin/eatrd"
grep -q 'edited by tests/package.sh' /etc/eatr/eatr.toml || die "remove lost the edited config"
DEBIAN_FRONTEND=noninteractive dpkg -i --force-confold "$amd64" >/dev/null
grep -q 'edited by tests/package.sh' /etc/eatr/eatr.toml || die "reinstall lost the edited config"

say "purge"
dpkg --purge eatr >/dev/null
[[ ! -e /etc/eatr/eatr.toml ]] || die "purge left /etc/eatr/eatr.toml"
getent passwd eatr >/dev/null && die "purge left the eatr user"

say "lintian"
expected=tests/lintian-expected.txt
tags=$( { lintian --no-tag-display-limit "$amd64" "$arm64" 2>&1 || true; } \
    | sed -n 's/^[EWI]: eatr[^:]*: \([a-z0-9-]*\).*/\1/p' | sort -u)
unexplained=$(comm -23 <(echo "$tags" | sed '/^$/d') <(sed 's/ *#.*//; /^$/d' "$expected" | sort -u))
if [[ -n $unexplained ]]; then
    lintian --no-tag-display-limit "$amd64" "$arm64" >&2 || true
    die "lintian tags not explained in $expected: $unexplained"
fi
say "ok: $amd64 and $arm64 built; installed, verified, upgraded, removed and purged with the config kept; lintian: ${tags//$'\n'/ }"
