#!/usr/bin/env bash
# The live systemd test (run by .ci/run): the units under a real systemd, sandboxing and all.
# A container made from this host's own root filesystem (no registry) boots systemd as PID 1;
# install.sh puts the release node binaries, the units and deploy/systemd/test-config/ in
# place; the test then starts sim-world and a sensor-node@ and controller-node@ per City1
# intersection and checks that
#   - every unit becomes active through READY=1 (Type=notify) with its STATUS= text, on zenoh
#     over mutual TLS (QUIC) with its own certificate, the router's access control on, and
#     sealing with its intersection's pre-shared key (provision.sh made the files);
#   - a process without a certificate cannot join the deployment;
#   - SIGKILL of controller-node@2 puts signal 2 on its own fixed plan, systemd restarts the
#     controller (Restart=on-failure) and the signal returns to it;
#   - SIGSTOP of sensor-node@1 (a hung process: no more watchdog pings) puts controller 1 on
#     its fixed plan, systemd kills the sensor at the watchdog limit and restarts it, and
#     adaptive control resumes;
#   - the episode completes with no clearance violation.
# Every wait has a deadline; the container and its image are removed on exit. Where Docker or
# the host's systemd is missing, the engine cannot run systemd or systemd never boots in the
# container, it says SKIPPED, or, under CI=true, fails.
#
#   deploy/systemd/test-live.sh       # uses $CARGO_TARGET_DIR/release (else target/release)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
started=$SECONDS
log() { printf '[systemd-test %s +%3ds] %s\n' "$(date -u +%H:%M:%S)" "$((SECONDS - started))" "$*"; }
# Outside CI a test that cannot run says SKIPPED and exits 0; under CI=true it fails.
skip() {
  echo "=================================================================="
  case "${CI:-}" in
    [Tt][Rr][Uu][Ee] | 1)
      echo "FAILED: live systemd test could not run, and CI=true allows no skip: $*"
      echo "=================================================================="
      exit 1
      ;;
  esac
  echo "SKIPPED: live systemd test: $*"
  echo "=================================================================="
  exit 0
}
fail() { log "FAIL: $*"; exit 1; }

command -v docker >/dev/null || skip "no docker client"
docker info >/dev/null 2>&1 || skip "no Docker engine answers"
[ -x /lib/systemd/systemd ] || skip "this host has no systemd to boot (apt-get install systemd)"
bin_dir="${CARGO_TARGET_DIR:-$repo/target}/release"
for n in sim-world sensor-node channel-sim controller-node fuzzylight; do
  [ -x "$bin_dir/$n" ] || fail "missing $bin_dir/$n (cargo build --release --workspace --bins)"
done

image="fuzzylight-systemd-host:ci-$$"
name="fuzzylight-systemd-$$"
cleanup() {
  local rc=$?
  if [ "$rc" -ne 0 ] && docker inspect "$name" >/dev/null 2>&1; then
    echo "---- journal of the fuzzylight units"
    docker exec "$name" journalctl --no-pager -o short-precise -u 'sim-world' -u 'sensor-node@*' \
      -u 'controller-node@*' 2>/dev/null | grep -v '"event":"progress"' | tail -n 60 || true
  fi
  [ -n "${FL_KEEP_CONTAINER:-}" ] || docker rm -f "$name" >/dev/null 2>&1 || true
  docker image rm "$image" >/dev/null 2>&1 || true
  if [ "$rc" -eq 0 ]; then log "PASSED in $((SECONDS - started)) s"; else log "FAILED (exit $rc)"; fi
}
trap cleanup EXIT

log "importing this host's root filesystem as $image (systemd $(/lib/systemd/systemd --version | head -n 1 | awk '{print $2}'))"
excludes=()
for d in proc sys dev run tmp work root home mnt opt media var/lib/docker var/cache var/log usr/local \
         usr/share/doc usr/share/man usr/lib/jvm usr/lib/gcc usr/lib/google-cloud-sdk usr/lib/postgresql; do
  excludes+=("--exclude=./$d")
done
excludes+=("--exclude=./usr/lib/llvm-*" "--exclude=./usr/lib/x86_64-linux-gnu/libLLVM*")
dirs=()
for d in bin sbin lib lib64 usr etc var; do [ -e "/$d" ] && dirs+=("./$d"); done
tar -C / -c --one-file-system "${excludes[@]}" -f - "${dirs[@]}" 2>/dev/null \
  | docker import - "$image" >/dev/null || fail "docker import of the host root failed"

log "booting systemd in container $name"
if ! docker run -d --name "$name" --cap-add SYS_ADMIN \
  --security-opt seccomp=unconfined --security-opt apparmor=unconfined \
  --tmpfs /run --tmpfs /run/lock --tmpfs /tmp -v /sys/fs/cgroup:/sys/fs/cgroup:rw \
  --network none -v "$repo:/src:ro" -v "$bin_dir:/bin-in:ro" \
  "$image" /lib/systemd/systemd >/dev/null 2>&1; then
  skip "this Docker engine cannot run a systemd container"
fi
ct() { docker exec "$name" "$@"; }
deadline=$((SECONDS + 60))
until state="$(ct systemctl is-system-running 2>/dev/null)"; [ "$state" = running ] || [ "$state" = degraded ]; do
  [ "$SECONDS" -lt "$deadline" ] || skip "systemd did not come up in the container (state: ${state:-none})"
  ct true >/dev/null 2>&1 || skip "the systemd container exited: $(docker logs "$name" 2>&1 | tail -n 3)"
  sleep 1
done
log "systemd in the container: $state"

ct bash /src/deploy/systemd/install.sh --bin-dir /bin-in --config-dir /src/deploy/systemd/test-config | sed 's/^/    /'
ct systemctl daemon-reload
ct bash /src/deploy/systemd/provision.sh --intersections 4 --scope systemd-test --fuzzylight /bin-in/fuzzylight | sed 's/^/    /'

# wait_journal SECONDS REGEX WHAT [UNIT]: a journal line of UNIT (default sim-world) matching
# REGEX, in $line.
wait_journal() {
  local t=$1 re=$2 what=$3 unit=${4:-sim-world}
  # grep reads a process substitution, so the wait ends at the match, not when the follower
  # (stopped by the timeout, or at its next write) ends.
  line="$(grep -m 1 -E "$re" < <(timeout "$t" docker exec "$name" journalctl -u "$unit" -o cat -f --no-pager -n all 2>/dev/null))" || true
  [ -n "$line" ] || fail "no $what within $t s"
  log "$unit: $what: $line"
}
show() { ct systemctl show -p "$2" --value "$1"; }

log "systemctl start sim-world (Type=notify: returns once READY=1 arrived)"
ct systemctl start sim-world
nodes=()
for i in 0 1 2 3; do nodes+=("controller-node@$i" "sensor-node@$i"); done
log "systemctl start ${nodes[*]}"
ct systemctl start "${nodes[@]}"
for u in sim-world "${nodes[@]}"; do
  [ "$(show "$u" ActiveState)" = active ] || fail "$u is $(show "$u" ActiveState)"
  status="$(show "$u" StatusText)"
  [ -n "$status" ] || fail "$u sent no STATUS with READY"
  log "ok: $u active, status \"$status\", watchdog $(show "$u" WatchdogUSec)"
done
wait_journal 60 '"event":"started"' "every node present"
wait_journal 10 'keyed: sealed handshake and data' "keyed sensor" sensor-node@0
wait_journal 10 'keyed: sealed handshake and data required' "keyed controller" controller-node@0
log "ATTACK: a process with the CA but no certificate of its own dials quic/127.0.0.1:7447"
if rogue="$(ct timeout 60 setpriv --reuid=fuzzylight --regid=fuzzylight --clear-groups \
    /usr/local/bin/sensor-node --intersections 0 --set scope=systemd-test \
    --set 'zenoh.connect=["quic/127.0.0.1:7447"]' --set zenoh.connect_timeout_ms=5000 \
    --set zenoh.tls.ca=/etc/fuzzylight/tls/ca.pem --set zenoh.tls.mtls=false 2>&1)"; then
  fail "a node without a certificate joined: $(tail -n 3 <<< "$rogue")"
fi
log "ok: it could not open a session: $(grep -v '^\s*$' <<< "$rogue" | tail -n 1 | cut -c1-200)"
wait_journal 60 '"event":"progress","step":([3-9][0-9]{2}|[0-9]{4,})[,}]' "step 300 reached"

pid="$(show controller-node@2 MainPID)"
log "FAULT: kill -9 controller-node@2 (pid $pid)"
ct kill -9 "$pid"
wait_journal 30 '"event":"signal_plan","intersection":2,"step":[0-9]+,"local":true' "signal 2 on its own fixed plan"
wait_journal 60 '"event":"signal_plan","intersection":2,"step":[0-9]+,"local":false' "signal 2 back with its restarted controller"
[ "$(show controller-node@2 NRestarts)" -ge 1 ] || fail "controller-node@2 was not restarted by systemd"
log "ok: systemd restarted controller-node@2 ($(show controller-node@2 NRestarts) restart)"

pid="$(show sensor-node@1 MainPID)"
log "FAULT: kill -STOP sensor-node@1 (pid $pid): hung, no more watchdog pings"
ct kill -STOP "$pid"
wait_journal 30 '"event":"controller_mode","intersection":1,"step":[0-9]+,"fallback":true' "controller 1 on its fixed plan"
wait_journal 30 'Watchdog timeout' "watchdog timeout" sensor-node@1
wait_journal 60 '"event":"controller_mode","intersection":1,"step":[0-9]+,"fallback":false' "controller 1 adaptive again"
[ "$(show sensor-node@1 NRestarts)" -ge 1 ] || fail "sensor-node@1 was not restarted"
log "ok: systemd restarted sensor-node@1 after the watchdog timeout"

wait_journal 120 '"event":"report"' "report"
for kv in '"completed":true' '"clearance_violations":0,' '"sim_steps":3000,' '"rejected_requests":0,'; do
  grep -q "$kv" <<< "$line" || fail "report lacks $kv"
  log "ok: report has $kv"
done
grep -qE '"signal_fallbacks":[1-9]' <<< "$line" || fail "no signal fallback counted"
grep -qE '"controller_fallbacks":[1-9]' <<< "$line" || fail "no controller fallback counted"
log "ok: fallbacks counted"
deadline=$((SECONDS + 30))
until [ "$(show sim-world ActiveState)" = inactive ]; do
  [ "$SECONDS" -lt "$deadline" ] || fail "sim-world did not stop after its episode"
  sleep 1
done
[ "$(show sim-world Result)" = success ] || fail "sim-world ended with $(show sim-world Result)"
log "ok: sim-world exited cleanly after the episode (not restarted: $(show sim-world NRestarts) restarts)"
