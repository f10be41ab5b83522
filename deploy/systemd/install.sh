#!/usr/bin/env bash
# Installs the FuzzyLight node binaries, units and configuration into a root (default /).
#
#   deploy/systemd/install.sh [--root DIR] [--bin-dir target/release] [--config-dir DIR]
#
# --bin-dir: where the release binaries are (cargo build --release -p fuzzylight-sim-world
#   -p fuzzylight-sensor-node -p fuzzylight-channel-sim -p fuzzylight-controller-node
#   --features node --bins). --config-dir: the TOML and env files to put in /etc/fuzzylight
#   when it holds none yet (default: deploy/examples/rsu). Existing configuration is never
#   overwritten. On a live system (root /), run `systemctl daemon-reload` afterwards; the
#   script does not start anything.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
root=/
bin_dir="$repo/target/release"
config_dir="$repo/deploy/examples/rsu"
while [ $# -gt 0 ]; do
  case "$1" in
    --root) root="$2"; shift 2 ;;
    --bin-dir) bin_dir="$2"; shift 2 ;;
    --config-dir) config_dir="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
nodes=(sim-world sensor-node channel-sim controller-node)
for n in "${nodes[@]}"; do
  [ -x "$bin_dir/$n" ] || { echo "missing $bin_dir/$n (build it first)" >&2; exit 1; }
done
install -d "$root/usr/local/bin" "$root/etc/systemd/system" "$root/usr/lib/sysusers.d" \
  "$root/etc/fuzzylight" "$root/usr/local/share/doc/fuzzylight/systemd"
for n in "${nodes[@]}"; do
  install -m 0755 "$bin_dir/$n" "$root/usr/local/bin/$n"
done
install -m 0644 "$here"/*.service "$here"/fuzzylight.target "$root/etc/systemd/system/"
install -m 0644 "$here/fuzzylight.sysusers" "$root/usr/lib/sysusers.d/fuzzylight.conf"
install -m 0644 "$here/README.md" "$root/usr/local/share/doc/fuzzylight/systemd/README.md"
if [ "$root" = / ] && command -v systemd-sysusers >/dev/null; then
  systemd-sysusers fuzzylight.conf
fi
# The configuration is readable by the nodes' group only (it may name keys), where the group
# exists in the target root.
if grep -q '^fuzzylight:' "$root/etc/group" 2>/dev/null; then
  owner=(-o root -g fuzzylight)
  chown root:fuzzylight "$root/etc/fuzzylight" && chmod 0750 "$root/etc/fuzzylight"
else
  owner=()
fi
for f in "$config_dir"/*.toml "$config_dir"/*.env; do
  [ -e "$f" ] || continue
  dest="$root/etc/fuzzylight/$(basename "$f")"
  if [ -e "$dest" ]; then
    echo "keeping existing $dest"
  else
    install -m 0640 "${owner[@]}" "$f" "$dest"
  fi
done
echo "installed into $root"
