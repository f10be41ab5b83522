#!/usr/bin/env bash
# Builds the node image (default tag fuzzylight-edge:local) FROM scratch: the four release node
# binaries (debug info stripped), the shared libraries `ldd` says they load, and a minimal /etc.
# No registry is involved.
#
#   deploy/compose/build-images.sh [BIN_DIR]
#
# BIN_DIR defaults to $CARGO_TARGET_DIR/release (else target/release); build the binaries first
# (cargo build --release --workspace --bins).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
bin_dir="${1:-${CARGO_TARGET_DIR:-$repo/target}/release}"
tag="${FUZZYLIGHT_IMAGE:-fuzzylight-edge:local}"
nodes=(sim-world sensor-node channel-sim controller-node)
for n in "${nodes[@]}"; do
  [ -x "$bin_dir/$n" ] || { echo "build-images: missing $bin_dir/$n (build the node binaries first)" >&2; exit 1; }
done
ctx="$(mktemp -d)"
trap 'rm -rf "$ctx"' EXIT
root="$ctx/rootfs"
mkdir -p "$root/usr/local/bin" "$root/etc/fuzzylight" "$root/tmp" "$root/var/lib/fuzzylight"
chmod 1777 "$root/tmp"
for n in "${nodes[@]}"; do
  cp "$bin_dir/$n" "$root/usr/local/bin/$n"
  if command -v strip >/dev/null; then strip --strip-debug "$root/usr/local/bin/$n"; fi
  # The libraries and the dynamic loader, at the paths the binary asks for.
  ldd "$bin_dir/$n" | awk '/=> \//{print $3} /^[[:space:]]*\/.*ld-linux/{print $1}' | while read -r lib; do
    [ -e "$root$lib" ] || cp -L --parents "$lib" "$root"
  done
done
# The loader resolves these through /lib64 and /lib on merged-/usr hosts: keep both forms.
for d in lib lib64; do
  if [ -L "/$d" ] && [ -d "$root/$d" ] && [ ! -L "$root/$d" ]; then
    mkdir -p "$root/usr/$d" && cp -a "$root/$d/." "$root/usr/$d/"
  fi
done
cat > "$root/etc/passwd" <<'P'
root:x:0:0:root:/root:/nonexistent
fuzzylight:x:10001:10001:FuzzyLight edge:/var/lib/fuzzylight:/nonexistent
P
cat > "$root/etc/group" <<'G'
root:x:0:
fuzzylight:x:10001:
G
printf 'hosts: files dns\n' > "$root/etc/nsswitch.conf"
chown -R 10001:10001 "$root/var/lib/fuzzylight"
cat > "$ctx/Dockerfile" <<'D'
FROM scratch
COPY rootfs/ /
USER 10001:10001
WORKDIR /var/lib/fuzzylight
# The heartbeat file behind `<node> --healthcheck` (see runtime/src/notify.rs).
ENV FUZZYLIGHT_HEALTH_FILE=/tmp/fuzzylight.health
LABEL org.opencontainers.image.title="FuzzyLight edge nodes" \
      org.opencontainers.image.description="sim-world, sensor-node, channel-sim, controller-node"
D
echo "build-images: $(du -sh "$root" | cut -f1) root filesystem; building $tag"
docker build --quiet -t "$tag" "$ctx"
# Smoke check: the binaries start inside the image (dynamic libraries all there).
for n in "${nodes[@]}"; do
  docker run --rm --network none --entrypoint "/usr/local/bin/$n" "$tag" --version
done
docker image ls "$tag"
