#!/usr/bin/env bash
# Installs the hotcell cell daemon on the cell computer, idempotently:
#   - the system group and user `hotcell` (member of dialout and video),
#   - the binary to $PREFIX/bin/hotcell (default /usr/local),
#   - the cell config to /etc/hotcell/cell.toml (an existing one is kept),
#   - the udev rules to /etc/udev/rules.d/99-hotcell.rules,
#   - the CAN buses' systemd-networkd files (bitrate, bus-off restart) to
#     /etc/systemd/network/,
#   - the systemd units to /etc/systemd/system/hotcell.service (the daemon)
#     and hotcell-control@.service (a controller: hotcell-control@cobot).
#
# Usage (as root, from the repository):
#   cargo build --release --bin hotcell
#   scripts/install.sh [--binary PATH] [--config PATH]
# Then: systemctl enable --now hotcell; hotcell status;
#       systemctl start hotcell-control@cobot (the cobot controller)
#
# DESTDIR=DIR stages every file under DIR instead and skips what changes
# the running system (users, udevadm, systemctl): scripts/check-deploy.sh
# uses it.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
binary="$here/target/release/hotcell"
config="$here/config/sim-cell.toml"
prefix="${PREFIX:-/usr/local}"
dest="${DESTDIR:-}"

while (($#)); do
    case "$1" in
        --binary) binary="$2"; shift 2 ;;
        --config) config="$2"; shift 2 ;;
        -h|--help) sed -n '2,20p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "install.sh: unknown argument: $1" >&2; exit 2 ;;
    esac
done

[[ -x "$binary" ]] || { echo "install.sh: no executable $binary (cargo build --release --bin hotcell)" >&2; exit 1; }
[[ -f "$config" ]] || { echo "install.sh: no config $config" >&2; exit 1; }
if [[ -z "$dest" && $(id -u) -ne 0 ]]; then
    echo "install.sh: run as root (or set DESTDIR to stage the files)" >&2
    exit 1
fi

say() { echo "install.sh: $*"; }

# The group and user (the running system only).
if [[ -z "$dest" ]]; then
    if ! getent group hotcell >/dev/null; then
        groupadd --system hotcell
        say "created group hotcell"
    fi
    if ! id -u hotcell >/dev/null 2>&1; then
        useradd --system --gid hotcell --home-dir /var/lib/hotcell --no-create-home \
            --shell /usr/sbin/nologin --comment "hotcell cell daemon" hotcell
        say "created user hotcell"
    fi
    for g in dialout video; do
        if getent group "$g" >/dev/null && ! id -nG hotcell | tr ' ' '\n' | grep -qx "$g"; then
            usermod -a -G "$g" hotcell
            say "added hotcell to $g"
        fi
    done
fi

owner=()
[[ -z "$dest" ]] && owner=(-o root -g hotcell)

install -D -m 0755 "$binary" "$dest$prefix/bin/hotcell"
say "installed $prefix/bin/hotcell"

install -d -m 0750 "${owner[@]}" "$dest/etc/hotcell"
if [[ -e "$dest/etc/hotcell/cell.toml" ]]; then
    say "kept the existing /etc/hotcell/cell.toml"
else
    install -m 0640 "${owner[@]}" "$config" "$dest/etc/hotcell/cell.toml"
    say "installed /etc/hotcell/cell.toml from $config"
    # A deployed cell records every run (issue 8): a config without a
    # [recording] section (the simulated cell's: its test runs must not
    # record) gets the deployed one.
    if ! grep -q '^\[recording\]' "$dest/etc/hotcell/cell.toml"; then
        cat >> "$dest/etc/hotcell/cell.toml" <<'TOML'

# Added by scripts/install.sh: every run of the daemon is recorded.
[recording]
directory = "/var/lib/hotcell/recordings"
keep = 50
compression = "zstd"
TOML
        say "added a [recording] section to /etc/hotcell/cell.toml (/var/lib/hotcell/recordings, newest 50)"
    fi
fi

install -D -m 0644 "$here/udev/99-hotcell.rules" "$dest/etc/udev/rules.d/99-hotcell.rules"
say "installed /etc/udev/rules.d/99-hotcell.rules"

for f in "$here"/deploy/network/*.network; do
    install -D -m 0644 "$f" "$dest/etc/systemd/network/$(basename "$f")"
    say "installed /etc/systemd/network/$(basename "$f")"
done

unit="$dest/etc/systemd/system/hotcell.service"
install -d -m 0755 "$(dirname "$unit")"
sed "s|/usr/local/bin/hotcell|$prefix/bin/hotcell|g" "$here/deploy/hotcell.service" > "$unit.tmp"
chmod 0644 "$unit.tmp"
mv "$unit.tmp" "$unit"
say "installed /etc/systemd/system/hotcell.service"

control_unit="$dest/etc/systemd/system/hotcell-control@.service"
sed "s|/usr/local/bin/hotcell|$prefix/bin/hotcell|g" "$here/deploy/hotcell-control@.service" > "$control_unit.tmp"
chmod 0644 "$control_unit.tmp"
mv "$control_unit.tmp" "$control_unit"
say "installed /etc/systemd/system/hotcell-control@.service"

if [[ -z "$dest" ]]; then
    if command -v udevadm >/dev/null && [[ -d /run/udev ]]; then
        udevadm control --reload && udevadm trigger
    fi
    if [[ -d /run/systemd/system ]]; then
        systemctl daemon-reload
        say "enable and start with: systemctl enable --now hotcell; then a controller: systemctl start hotcell-control@cobot"
    else
        say "systemd is not running here: the unit is installed but not loaded"
    fi
fi
