#!/usr/bin/env bash
# Installs iard as a systemd service on the lab machine. Run as root from the
# repository: builds the release binaries, creates the iard user, installs the
# binaries, the configuration (kept if present) and the unit, and starts it.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "$(id -u)" -ne 0 ]; then
  echo "install.sh: run as root" >&2
  exit 1
fi
cargo build --release --locked --bin iard --bin iarctl
id iard >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin --groups dialout iard
install -m 0755 target/release/iard target/release/iarctl /usr/local/bin/
install -d -m 0755 /etc/iard /usr/local/share/doc/iar
[ -f /etc/iard/iard.toml ] || install -m 0644 deploy/iard.toml /etc/iard/iard.toml
install -m 0644 README.md ARCHITECTURE.md /usr/local/share/doc/iar/
install -m 0644 deploy/iard.service /etc/systemd/system/iard.service
systemctl daemon-reload
systemctl enable --now iard.service
systemctl --no-pager status iard.service || true
