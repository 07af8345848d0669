#!/bin/sh
# Installs the flight stack on the companion computer (run as root there,
# from the repository, after `cargo build --release -p services --bin quadctl`,
# or with BIN=<path to a cross-built quadctl>). It does not enable or start
# the service: calibrate and check first (docs/deployment.md).
set -eu

BIN=${BIN:-target/release/quadctl}
PREFIX=${PREFIX:-/usr/local}
ETC=/etc/quadrotor

[ "$(id -u)" -eq 0 ] || { echo "install.sh: run as root" >&2; exit 1; }
[ -x "$BIN" ] || { echo "install.sh: $BIN not found: cargo build --release -p services --bin quadctl" >&2; exit 1; }

install -D -m 0755 "$BIN" "$PREFIX/bin/quadctl"

# A system user in dialout for the serial device.
if ! id quadrotor >/dev/null 2>&1; then
    useradd --system --home-dir /var/lib/quadrotor --shell /usr/sbin/nologin quadrotor
fi
usermod -a -G dialout quadrotor

# The base is replaced on every install; the vehicle's file (its calibration)
# only the first time.
install -d -m 0755 "$ETC"
install -m 0644 config/default.toml "$ETC/default.toml"
if [ ! -e "$ETC/companion.toml" ]; then
    install -m 0664 -g quadrotor config/companion.toml "$ETC/companion.toml"
fi
chgrp quadrotor "$ETC"
chmod 0775 "$ETC"

install -D -m 0644 docs/deployment.md "$PREFIX/share/doc/quadrotor/deployment.md"
# the unit names the package's paths (/usr/bin, /usr/share/doc): point them at PREFIX
sed -e "s#/usr/bin/quadctl#$PREFIX/bin/quadctl#" -e "s#/usr/share/doc/quadrotor#$PREFIX/share/doc/quadrotor#" \
    deploy/systemd/quadrotor.service >/etc/systemd/system/quadrotor.service
chmod 0644 /etc/systemd/system/quadrotor.service
systemctl daemon-reload

cat <<MSG
installed $PREFIX/bin/quadctl, $ETC/{default,companion}.toml, quadrotor.service.
Next (propellers off):
  1. edit $ETC/companion.toml: link.url, actuator.backend, processes.*.core
  2. sudo -u quadrotor quadctl calibrate gyro|accel|mag|rc|esc --config $ETC/companion.toml
  3. sudo -u quadrotor quadctl launch --preflight-only --config $ETC/companion.toml
  4. systemctl enable --now quadrotor; journalctl -u quadrotor -f
MSG
