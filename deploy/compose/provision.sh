#!/usr/bin/env bash
# Makes the secrets of the compose topology (compose.yaml), in OUT (default
# deploy/compose/secrets, which git ignores):
#   OUT/tls/   a CA and a certificate and key per node for zenoh over mutual TLS (the name
#              "world" in every certificate: the nodes dial quic/world:7447), and the router's
#              access control for scope "compose" (`fuzzylight certs`, deploy/TLS.md);
#   OUT/keys/  the pre-shared key of each intersection, mode 600 (`fuzzylight keygen`).
# The CA's private key stays in OUT/tls/ca.key: no container mounts it.
#
#   deploy/compose/provision.sh [OUT]
#
# Run as root, it gives the files to the image's user (10001, or FL_UID/FL_GID); otherwise the
# files stay yours: run compose with FL_UID=$(id -u) FL_GID=$(id -g).
# FUZZYLIGHT_BIN: the fuzzylight CLI (default: $CARGO_TARGET_DIR/release/fuzzylight, else
# target/release/fuzzylight, else fuzzylight on PATH). FL_KEY_SEED: derive the keys from a
# seed (reproducible test topologies only).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
out="${1:-$here/secrets}"
intersections=4
bin="${FUZZYLIGHT_BIN:-${CARGO_TARGET_DIR:-$repo/target}/release/fuzzylight}"
if [ ! -x "$bin" ]; then
  bin="$(command -v fuzzylight || true)"
  [ -n "$bin" ] || { echo "provision: no fuzzylight CLI (cargo build --release -p fuzzylight-deploy, or set FUZZYLIGHT_BIN)" >&2; exit 1; }
fi
if [ -e "$out/keys" ] || [ -e "$out/tls/ca.pem" ]; then
  echo "provision: $out already holds secrets; remove it first to make new ones" >&2
  exit 1
fi
mkdir -p "$out"
"$bin" certs --out "$out/tls" --intersections "$intersections" --channels 1 --host world --scope compose > /dev/null
"$bin" keygen --intersections "$intersections" --out "$out/keys" ${FL_KEY_SEED:+--seed "$FL_KEY_SEED"} > /dev/null
uid="${FL_UID:-10001}" gid="${FL_GID:-10001}"
if [ "$(id -u)" = 0 ]; then
  chown -R "$uid:$gid" "$out"
  owner="$uid:$gid"
else
  owner="$(id -u):$(id -g) (run compose with FL_UID=$(id -u) FL_GID=$(id -g))"
fi
chmod 700 "$out" "$out/tls" "$out/keys"
echo "provision: secrets of $intersections intersections in $out, owned by $owner"
