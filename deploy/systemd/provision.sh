#!/usr/bin/env bash
# Makes the secrets the units load (README.md "Secrets") on a host that runs the whole
# deployment, or on the admin machine that hands each host its own files:
#   <root>/etc/fuzzylight/tls/   a CA and a certificate and key per node for zenoh over mutual
#                                TLS, and the router's access control (`fuzzylight certs`);
#   <root>/etc/fuzzylight/keys/  each intersection's pre-shared key (`fuzzylight keygen`).
# Private keys are mode 600 and, where the fuzzylight user exists, owned by it (the world and
# the channel read the keys directly; the sensor and controller units get theirs as systemd
# credentials). Existing secrets are kept: remove them first to make new ones.
#
#   deploy/systemd/provision.sh --intersections N [--channels C] [--host NAME]... [--scope S]
#                               [--root DIR] [--fuzzylight BIN]
#
# --host: every name and address the nodes dial the router by (repeatable; default localhost
# and 127.0.0.1). --scope: the deployment scope of the access control (default city1).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
root=/
intersections=""
channels=0
scope=city1
hosts=()
bin="${CARGO_TARGET_DIR:-$repo/target}/release/fuzzylight"
while [ $# -gt 0 ]; do
  case "$1" in
    --root) root="$2"; shift 2 ;;
    --intersections) intersections="$2"; shift 2 ;;
    --channels) channels="$2"; shift 2 ;;
    --host) hosts+=(--host "$2"); shift 2 ;;
    --scope) scope="$2"; shift 2 ;;
    --fuzzylight) bin="$2"; shift 2 ;;
    *) echo "provision: unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -n "$intersections" ] || { echo "provision: --intersections N is required" >&2; exit 2; }
if [ ! -x "$bin" ]; then
  bin="$(command -v fuzzylight || true)"
  [ -n "$bin" ] || { echo "provision: no fuzzylight CLI (cargo build --release -p fuzzylight-deploy, or --fuzzylight BIN)" >&2; exit 1; }
fi
etc="$root/etc/fuzzylight"
for d in tls keys; do
  if [ -n "$(ls -A "$etc/$d" 2>/dev/null)" ]; then
    echo "provision: $etc/$d already holds files; keeping them (remove it to make new ones)" >&2
    exit 1
  fi
done
install -d -m 0750 "$etc"
"$bin" certs --out "$etc/tls" --intersections "$intersections" --channels "$channels" --scope "$scope" "${hosts[@]}" > /dev/null
"$bin" keygen --intersections "$intersections" --out "$etc/keys" > /dev/null
if grep -q '^fuzzylight:' "$root/etc/passwd" 2>/dev/null; then
  chown -R fuzzylight:fuzzylight "$etc/tls" "$etc/keys"
  owner=fuzzylight
else
  owner="$(id -un) (no fuzzylight user in $root/etc/passwd: chown the private keys to the units' user)"
fi
chmod 0750 "$etc/tls" "$etc/keys"
echo "provision: certificates and keys of $intersections intersections and $channels channels in $etc, owned by $owner"
echo "provision: the CA's private key is $etc/tls/ca.key: move it off the host once every certificate is made"
