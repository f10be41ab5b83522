#!/usr/bin/env bash
# The compose test (run by .ci/run): builds the node image, brings the City1 topology of
# compose.yaml up, and checks
#   1. a whole episode (3600 steps, lockstep, Gaussian noise s = 1 on the channel; every link
#      TLS with mutual authentication and the router's access control, every message sealed
#      with its intersection's key) completes with exactly the results of the keyed
#      `fuzzylight bench` in one process, no clearance violation, no missed deadline, no
#      fallback, no refused command;
#   2. on a fresh, paced topology: a container without a certificate cannot join; `docker kill` of controller 2 puts signal 2 on its own fixed
#      plan; `docker network disconnect` of sensor 1 puts controller 1 on its fixed plan;
#      `docker network connect` brings adaptive control back; the episode still completes
#      with no clearance violation and the fallbacks counted; controller 0's /healthz, /readyz
#      and /metrics, scraped from another container, answer and its decision counter rises.
# Every wait has a deadline; the topologies are torn down on exit, failure included.
# Without a Docker engine (or compose) it says SKIPPED and exits 0, or, under CI=true, fails.
#
#   deploy/compose/test.sh          # uses $CARGO_TARGET_DIR/release (else target/release)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
started=$SECONDS

log() { printf '[compose-test %s +%3ds] %s\n' "$(date -u +%H:%M:%S)" "$((SECONDS - started))" "$*"; }
# Outside CI a test that cannot run says SKIPPED and exits 0; under CI=true it fails.
skip() {
  echo "=================================================================="
  case "${CI:-}" in
    [Tt][Rr][Uu][Ee] | 1)
      echo "FAILED: compose test could not run, and CI=true allows no skip: $*"
      echo "=================================================================="
      exit 1
      ;;
  esac
  echo "SKIPPED: compose test: $*"
  echo "=================================================================="
  exit 0
}

command -v docker >/dev/null || skip "no docker client on this machine"
docker info >/dev/null 2>&1 || skip "no Docker engine answers (docker info failed)"
if docker compose version >/dev/null 2>&1; then
  compose_cmd=(docker compose)
elif command -v docker-compose >/dev/null; then
  compose_cmd=(docker-compose)
else
  skip "neither 'docker compose' nor docker-compose is installed"
fi
log "using ${compose_cmd[*]} ($("${compose_cmd[@]}" version --short 2>/dev/null || echo '?')), engine $(docker version --format '{{.Server.Version}}')"

bin_dir="${CARGO_TARGET_DIR:-$repo/target}/release"
log "building the release binaries (the README's build; a no-op after cargo test --workspace --release)"
(cd "$repo" && cargo build --release --quiet --workspace --bins)

export FL_IMAGE="fuzzylight-edge:ci-$$"
log "building image $FL_IMAGE from $bin_dir"
FUZZYLIGHT_IMAGE="$FL_IMAGE" "$here/build-images.sh" "$bin_dir" 2>&1 | grep -v -i 'deprecated\|buildx\|docs.docker' | sed 's/^/    /'

log_dir="${FL_COMPOSE_LOG_DIR:-${TMPDIR:-/tmp}/fuzzylight-compose-test-$$}"
mkdir -p "$log_dir"
export FL_SECRETS="$log_dir/secrets"
log "provisioning certificates and keys into $FL_SECRETS"
rm -rf "$FL_SECRETS"
FUZZYLIGHT_BIN="$bin_dir/fuzzylight" "$here/provision.sh" "$FL_SECRETS" | sed 's/^/    /'
if [ "$(id -u)" != 0 ]; then export FL_UID="$(id -u)" FL_GID="$(id -g)"; fi
projects=()
compose() { local p=$1; shift; "${compose_cmd[@]}" -f "$here/compose.yaml" -p "$p" "$@"; }
teardown() {
  local p=$1
  compose "$p" logs --no-color > "$log_dir/$p.log" 2>&1 || true
  compose "$p" down -v --remove-orphans -t 3 > /dev/null 2>&1 || true
}
cleanup() {
  local rc=$?
  for p in "${projects[@]}"; do teardown "$p"; done
  docker image rm "$FL_IMAGE" > /dev/null 2>&1 || true
  if [ "$rc" -eq 0 ]; then
    log "PASSED in $((SECONDS - started)) s (container logs in $log_dir)"
  else
    log "FAILED (exit $rc); container logs in $log_dir"
    for p in "${projects[@]}"; do
      echo "---- last lines of $log_dir/$p.log"
      tail -n 40 "$log_dir/$p.log" 2>/dev/null || true
    done
  fi
}
trap cleanup EXIT

fail() { log "FAIL: $*"; exit 1; }
cid() { compose "$1" ps -q "$2"; }
# field JSON KEY: the value of "KEY" in a one-line JSON object (numbers, booleans, strings).
field() { grep -o "\"$2\":[^,}]*" <<< "$1" | head -n 1 | cut -d: -f2- | tr -d '"'; }

# wait_event PROJECT SECONDS REGEX WHAT: waits for a line of the world's stdout (its JSON event
# lines) matching REGEX; the line is in $line.
wait_event() {
  local p=$1 t=$2 re=$3 what=$4 world
  world="$(cid "$p" world)"
  [ -n "$world" ] || fail "no world container in $p"
  # grep reads a process substitution, so the wait ends at the match, not when the follower
  # (stopped by the timeout, or at its next write) ends.
  line="$(grep -m 1 -E "$re" < <(timeout "$t" docker logs -f "$world" 2> /dev/null))" || true
  [ -n "$line" ] || fail "no $what within $t s"
  log "world: $what: $line"
}

# wait_healthy PROJECT SECONDS N: waits until N containers of the project report healthy.
wait_healthy() {
  local p=$1 t=$2 n=$3 deadline=$((SECONDS + $2)) healthy
  while :; do
    healthy=0
    for c in $(compose "$p" ps -q); do
      [ "$(docker inspect -f '{{if .State.Health}}{{.State.Health.Status}}{{end}}' "$c")" = healthy ] && healthy=$((healthy + 1))
    done
    [ "$healthy" -ge "$n" ] && { log "$healthy containers healthy"; return 0; }
    [ "$SECONDS" -lt "$deadline" ] || fail "only $healthy of $n containers healthy after $t s"
    # A healthcheck runs every 2 s: poll at that pace, bounded by the deadline.
    sleep 1
  done
}

expect() { # expect WHAT ACTUAL OP EXPECTED
  local what=$1 actual=$2 op=$3 want=$4 ok
  case "$op" in
    =) [ "$actual" = "$want" ] && ok=1 ;;
    -ge) [ "$actual" -ge "$want" ] && ok=1 ;;
  esac
  [ -n "${ok:-}" ] || fail "$what: $actual (expected $op $want)"
  log "ok: $what = $actual"
}

# ---------------------------------------------------------------- 1. a whole episode
steps=3600
p1="flci$$a"
projects+=("$p1")
log "topology 1 ($p1): a whole episode of $steps steps, unpaced"
FL_STEPS=$steps FL_MIN_STEP_MS=0 compose "$p1" up -d 2>&1 | sed 's/^/    /'
wait_event "$p1" 180 '"event":"started"' "every node present"
wait_event "$p1" 300 '"event":"report"' "report"
report=$line
reference="$("$bin_dir/fuzzylight" bench --controller max-pressure --steps $steps --noise gaussian:1 --key-dir "$FL_SECRETS/keys" --json)"
log "in-process reference: $reference"
expect "completed" "$(field "$report" completed)" = true
expect "sim_steps" "$(field "$report" sim_steps)" = $steps
expect "clearance_violations" "$(field "$report" clearance_violations)" = 0
expect "missed_deadlines" "$(field "$report" missed_deadlines)" = 0
expect "signal_fallbacks" "$(field "$report" signal_fallbacks)" = 0
expect "controller_fallbacks" "$(field "$report" controller_fallbacks)" = 0
expect "rejected_requests" "$(field "$report" rejected_requests)" = 0
expect "controller_rejected" "$(field "$report" controller_rejected)" = 0
for k in log_att engine_att throughput vehicles stops_per_vehicle mean_queue decisions; do
  expect "$k (compose = in-process)" "$(field "$report" $k)" = "$(field "$reference" $k)"
done
# Sanity of the numbers themselves: most vehicles of the hour got through.
expect "throughput of $(field "$report" vehicles) vehicles" "$(field "$report" throughput)" -ge 1000
teardown "$p1"
log "topology 1 passed"

# ---------------------------------------------------------------- 2. faults
p2="flci$$b"
projects+=("$p2")
log "topology 2 ($p2): $steps steps paced at 20 ms per step; kill, partition, heal"
FL_STEPS=$steps FL_MIN_STEP_MS=20 compose "$p2" up -d 2>&1 | sed 's/^/    /'
wait_event "$p2" 180 '"event":"started"' "every node present"
wait_healthy "$p2" 60 10
net="$(docker inspect -f '{{range $k, $v := .NetworkSettings.Networks}}{{$k}} {{end}}' "$(cid "$p2" sensor-1)" | awk '{print $1}')"

log "ATTACK: a container with the CA but no certificate of its own dials quic/world:7447"
if rogue="$(timeout 60 docker run --rm --network "$net" --user "${FL_UID:-10001}:${FL_GID:-10001}" \
    -v "$FL_SECRETS/tls/ca.pem:/run/secrets/tls/ca.pem:ro" --entrypoint /usr/local/bin/sensor-node "$FL_IMAGE" \
    --intersections 1 --set scope=compose --set 'zenoh.connect=["quic/world:7447"]' \
    --set zenoh.connect_timeout_ms=5000 --set zenoh.tls.ca=/run/secrets/tls/ca.pem \
    --set zenoh.tls.mtls=false 2>&1)"; then
  fail "a node without a certificate joined: $(tail -n 3 <<< "$rogue")"
fi
log "ok: it could not open a session: $(grep -v '^\s*$' <<< "$rogue" | tail -n 1 | cut -c1-200)"
wait_event "$p2" 60 '"event":"progress","step":([3-9][0-9]{2}|[0-9]{4,})[,}]' "step 300 reached"

# decisions_of TEXT: controller 0's decisions (both modes) in a /metrics text.
decisions_of() {
  grep -E '^fuzzylight_controller_decisions_total\{intersection="0",' <<< "$1" | awk '{s += $NF} END {print s + 0}'
}
# scrape URL: GET from a fresh container on the topology's network (the image has no curl:
# the node binary's --scrape is the client).
scrape() {
  timeout 60 docker run --rm --network "$net" --user "${FL_UID:-10001}:${FL_GID:-10001}" \
    --entrypoint /usr/local/bin/controller-node "$FL_IMAGE" --scrape "$1"
}
log "METRICS: /healthz, /readyz and /metrics of controller-0, from another container"
expect "controller-0 /healthz" "$(scrape http://controller-0:9464/healthz | tr -d '\n')" = ok
expect "controller-0 /readyz" "$(scrape http://controller-0:9464/readyz | tr -d '\n')" = ready
metrics_before="$(scrape http://controller-0:9464/metrics)" || fail "scraping controller-0's /metrics"
decisions_before="$(decisions_of "$metrics_before")"
expect "controller-0 decisions at step 300+" "$decisions_before" -ge 1

victim="$(cid "$p2" controller-2)"
log "FAULT: docker kill controller-2 ($victim)"
docker kill "$victim" > /dev/null
wait_event "$p2" 30 '"event":"presence","role":"controller","id":2,"present":false' "controller 2 gone"
wait_event "$p2" 30 '"event":"signal_plan","intersection":2,"step":[0-9]+,"local":true' "signal 2 on its own fixed plan"
expect "reason" "$(field "$line" reason)" = "controller gone"

sensor="$(cid "$p2" sensor-1)"
log "FAULT: docker network disconnect $net sensor-1 ($sensor)"
docker network disconnect "$net" "$sensor"
wait_event "$p2" 30 '"event":"presence","role":"sensor","id":1,"present":false' "sensor 1 unreachable"
wait_event "$p2" 30 '"event":"controller_mode","intersection":1,"step":[0-9]+,"fallback":true' "controller 1 on its fixed plan"
fell_back_at="$(field "$line" step)"
# Let the fallback run for a while (about 100 steps: progress lines come every 36) before healing.
wait_event "$p2" 60 "\"event\":\"progress\",\"step\":($((fell_back_at / 36 * 36 + 108)))[,}]" "about 100 steps on the fixed plan"

log "HEAL: docker network connect $net sensor-1"
docker network connect "$net" "$sensor"
wait_event "$p2" 60 '"event":"presence","role":"sensor","id":1,"present":true' "sensor 1 back"
wait_event "$p2" 60 '"event":"controller_mode","intersection":1,"step":[0-9]+,"fallback":false' "controller 1 adaptive again"
back_at="$(field "$line" step)"
log "controller 1 ran its fixed plan from step $fell_back_at to step $back_at"
metrics_after="$(scrape http://controller-0:9464/metrics)" || fail "scraping controller-0's /metrics"
decisions_after="$(decisions_of "$metrics_after")"
expect "controller-0 decisions rose past $decisions_before" "$decisions_after" -ge $((decisions_before + 1))

wait_event "$p2" 180 '"event":"report"' "report"
report=$line
expect "completed" "$(field "$report" completed)" = true
expect "sim_steps" "$(field "$report" sim_steps)" = $steps
expect "clearance_violations" "$(field "$report" clearance_violations)" = 0
expect "signal_fallbacks" "$(field "$report" signal_fallbacks)" -ge 1
expect "signal_fallback_decisions" "$(field "$report" signal_fallback_decisions)" -ge 1
expect "controller_fallbacks" "$(field "$report" controller_fallbacks)" -ge 1
expect "controller_fallback_decisions" "$(field "$report" controller_fallback_decisions)" -ge 1
log "topology 2 passed"
