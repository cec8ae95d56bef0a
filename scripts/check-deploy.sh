#!/usr/bin/env bash
# Checks the deployment assets: `systemd-analyze verify` on the systemd units
# (the daemon's, and the controllers' template as instance `cobot`; with
# ExecStart pointing at the built binary, since verify requires an
# executable), and scripts/install.sh staged twice into a scratch DESTDIR
# (it must be idempotent and keep an edited config).
#
# Usage: scripts/check-deploy.sh [PATH-TO-HOTCELL-BINARY]
# (default: target/debug/hotcell, built if missing). Exits non-zero on any
# verify warning or failed check.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
binary="${1:-$here/target/debug/hotcell}"
if [[ ! -x "$binary" ]]; then
    (cd "$here" && cargo build --bin hotcell)
fi
binary=$(readlink -f "$binary")

if ! command -v systemd-analyze >/dev/null; then
    if [[ $(id -u) -eq 0 ]]; then
        DEBIAN_FRONTEND=noninteractive apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends systemd
    else
        echo "check-deploy: systemd-analyze missing (apt-get install systemd)" >&2
        exit 1
    fi
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# 1. The unit, with the built binary as ExecStart.
sed "s|/usr/local/bin/hotcell|$binary|g" "$here/deploy/hotcell.service" > "$work/hotcell.service"
if ! out=$(systemd-analyze verify "$work/hotcell.service" 2>&1); then
    echo "$out" >&2
    echo "check-deploy: FAIL: systemd-analyze verify" >&2
    exit 1
fi
# Unknown keys and bad values are only warnings: treat any output as failure.
if [[ -n "$out" ]]; then
    echo "$out" >&2
    echo "check-deploy: FAIL: systemd-analyze verify warned" >&2
    exit 1
fi
echo "check-deploy: ok: systemd-analyze verify deploy/hotcell.service"

# 1b. The controllers' template unit, as an instance (hotcell-control@cobot).
sed "s|/usr/local/bin/hotcell|$binary|g" "$here/deploy/hotcell-control@.service" > "$work/hotcell-control@cobot.service"
if ! out=$(systemd-analyze verify "$work/hotcell-control@cobot.service" 2>&1) || [[ -n "$out" ]]; then
    echo "$out" >&2
    echo "check-deploy: FAIL: systemd-analyze verify deploy/hotcell-control@.service" >&2
    exit 1
fi
# Its ExecStart names a controller the binary has.
"$binary" control --help | grep -q '^  cobot ' \
    || { echo "check-deploy: FAIL: \`hotcell control\` has no \`cobot\` controller" >&2; exit 1; }
echo "check-deploy: ok: systemd-analyze verify deploy/hotcell-control@.service (instance cobot)"

# 2. install.sh, staged twice.
bash -n "$here/scripts/install.sh"
stage="$work/root"
DESTDIR="$stage" PREFIX=/usr/local "$here/scripts/install.sh" --binary "$binary" >/dev/null
echo "# edited" >> "$stage/etc/hotcell/cell.toml"
DESTDIR="$stage" PREFIX=/usr/local "$here/scripts/install.sh" --binary "$binary" >/dev/null
for f in usr/local/bin/hotcell etc/hotcell/cell.toml etc/udev/rules.d/99-hotcell.rules etc/systemd/system/hotcell.service etc/systemd/system/hotcell-control@.service; do
    [[ -e "$stage/$f" ]] || { echo "check-deploy: FAIL: install.sh did not install /$f" >&2; exit 1; }
done
tail -n 1 "$stage/etc/hotcell/cell.toml" | grep -qx "# edited" \
    || { echo "check-deploy: FAIL: a second install.sh overwrote the edited config" >&2; exit 1; }
"$stage/usr/local/bin/hotcell" check "$stage/etc/hotcell/cell.toml" >/dev/null \
    || { echo "check-deploy: FAIL: the installed config does not check" >&2; exit 1; }
grep -q '^\[recording\]' "$stage/etc/hotcell/cell.toml" \
    || { echo "check-deploy: FAIL: the installed config has no [recording] section (a deployed cell records every run)" >&2; exit 1; }
[[ $(grep -c '^\[recording\]' "$stage/etc/hotcell/cell.toml") -eq 1 ]] \
    || { echo "check-deploy: FAIL: a second install.sh added a second [recording] section" >&2; exit 1; }
cmp -s "$here/deploy/hotcell.service" "$stage/etc/systemd/system/hotcell.service" \
    || { echo "check-deploy: FAIL: the installed unit differs from deploy/hotcell.service" >&2; exit 1; }
cmp -s "$here/deploy/hotcell-control@.service" "$stage/etc/systemd/system/hotcell-control@.service" \
    || { echo "check-deploy: FAIL: the installed unit differs from deploy/hotcell-control@.service" >&2; exit 1; }
echo "check-deploy: ok: scripts/install.sh (staged twice, idempotent, config kept)"
