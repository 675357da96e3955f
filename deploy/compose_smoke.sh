#!/usr/bin/env bash
# `make compose-smoke`: compose.yaml proved on this machine, not only validated. As root, it
#   1. installs docker.io, debootstrap and docker-compose (Debian's, 1.29) when missing;
#   2. starts a dockerd of its own (data-root under $DEXFACTORY_SMOKE_CACHE, exec-root, pid file and socket in
#      a temporary folder; no iptables rules, no docker0 bridge) and talks only to it;
#   3. builds a bookworm base image with debootstrap (no registry is reachable here; kept in the cached
#      data-root, as are the build layers, so a second run rebuilds only what changed), a tools image (Redis
#      from Debian's package, moto_server for S3) and the dexfactory image from a small staged context: the
#      sources, the torch wheel from `pip download torch==2.13.0` and the local Menagerie copy baked in;
#   4. starts compose.yaml + deploy/compose.smoke.yaml with secrets from deploy/gen-env.sh, ports on 127.0.0.1
#      and --scale sim-worker=3, waits until every service is healthy, runs deploy/compose_smoke_check.py (a
#      job of shard_size 1 through the API, the dataset downloaded and its episodes counted), and checks from
#      the workers' logs that all three sim workers ran shards;
#   5. tears everything down on exit, whatever happened: containers, networks and volumes, then the daemon;
#      it fails if a container, a network interface, a mount or a process of that daemon is left.
# Environment: DEXFACTORY_SMOKE_CACHE (default /var/cache/dexfactory-compose-smoke; remove it to start cold),
# SMOKE_TRAJECTORIES (default 6), SMOKE_HEALTH_TIMEOUT_S (default 900), SMOKE_KEEP_LOGS=DIR (copy the logs there),
# SMOKE_BENCH_CMD (a command run on the healthy stack after the check, with DXF_API_URL, DXF_API_KEY, DXF_COMPOSE
# and DXF_DOCKER set: bench/pipeline.py --compose uses it).
set -euo pipefail
start_s=$(date +%s)
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
CACHE=${DEXFACTORY_SMOKE_CACHE:-/var/cache/dexfactory-compose-smoke}
TRAJECTORIES=${SMOKE_TRAJECTORIES:-6}
SIM_WORKERS=3
PY=${SMOKE_PYTHON:-$REPO/.venv/bin/python}
log() { printf '[compose-smoke %4ss] %s\n' "$(($(date +%s) - start_s))" "$*" >&2; }
die() { log "FAILED: $*"; exit 1; }

[[ $(id -u) -eq 0 ]] || die "run as root (it starts its own dockerd)"
[[ -x $PY ]] || die "$PY missing: run make first (the check uses the SDK and dexfactory.datasets)"
missing=()
for cmd in dockerd:docker.io debootstrap:debootstrap docker-compose:docker-compose; do
  command -v "${cmd%%:*}" >/dev/null || missing+=("${cmd#*:}")
done
if ((${#missing[@]})); then
  log "installing ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
DOCKER_BIN=/usr/bin/docker  # the daemon's own client (another docker on PATH may be newer than the daemon)
[[ -x $DOCKER_BIN ]] || DOCKER_BIN=$(command -v docker)

mkdir -p "$CACHE"
exec 9>"$CACHE/lock"
flock -n 9 || die "another compose smoke holds $CACHE/lock"
RUN=$(mktemp -d /tmp/dxf-smoke.XXXXXX)
SOCK=$RUN/docker.sock
PROJECT=dxfsmoke$$
export DOCKER_HOST=unix://$SOCK COMPOSE_PROJECT_NAME=$PROJECT
dockerd_pid=""
COMPOSE=(docker-compose --env-file "$RUN/compose.env" -f "$REPO/compose.yaml" -f "$REPO/deploy/compose.smoke.yaml")
docker() { "$DOCKER_BIN" "$@"; }

cleanup() {
  local rc=$? leftover=0
  trap - EXIT INT TERM
  if [[ -n $dockerd_pid ]] && kill -0 "$dockerd_pid" 2>/dev/null; then
    if [[ $rc -ne 0 || -n ${SMOKE_KEEP_LOGS:-} ]] && [[ -f $RUN/compose.env ]]; then
      "${COMPOSE[@]}" logs --no-color >"$RUN/compose.log" 2>&1 || true
      [[ $rc -ne 0 ]] && { log "last lines of the services' logs:"; tail -n 60 "$RUN/compose.log" >&2 || true; }
    fi
    log "tearing down"
    [[ -f $RUN/compose.env ]] && { "${COMPOSE[@]}" down --volumes --remove-orphans --timeout 20 >/dev/null 2>&1 || true; }
    # Anything compose missed: this daemon holds nothing but the smoke's own.
    local ids
    ids=$(docker ps -aq 2>/dev/null || true)
    [[ -n $ids ]] && docker rm -f $ids >/dev/null 2>&1 || true
    docker network prune -f >/dev/null 2>&1 || true
    docker volume prune -f >/dev/null 2>&1 || true
    # The cache keeps the current images and their layers, not the ones earlier builds left untagged.
    docker image prune -f >/dev/null 2>&1 || true
    [[ -n $(docker ps -aq 2>/dev/null) ]] && { log "containers left"; leftover=1; }
    kill -TERM "$dockerd_pid" 2>/dev/null || true
    for _ in $(seq 60); do kill -0 "$dockerd_pid" 2>/dev/null || break; sleep 0.5; done
    kill -0 "$dockerd_pid" 2>/dev/null && { log "dockerd $dockerd_pid did not stop: killing it"; kill -KILL "$dockerd_pid"; }
    wait "$dockerd_pid" 2>/dev/null || true
  fi
  # dockerd leaves its exec-root's netns bind mount behind: unmount what is under the smoke's folders.
  local m
  for m in $(awk -v run="$RUN" -v data="$CACHE/docker" 'index($2, run) == 1 || index($2, data) == 1 {print $2}' \
      /proc/mounts | sort -r); do
    umount "$m" 2>/dev/null || umount -l "$m" 2>/dev/null || true
  done
  # Its containerd and shims ran under the exec-root; nothing may be left of them, nor a mount, nor a bridge.
  if pgrep -f -- "$RUN/" >/dev/null 2>&1; then log "processes left: $(pgrep -af -- "$RUN/" | head -5)"; leftover=1; fi
  if grep -qs -e "$CACHE/docker" -e "$RUN" /proc/mounts; then log "mounts left"; leftover=1; fi
  if ip -o link show type bridge 2>/dev/null | grep -q ' br-'; then log "bridges left: $(ip -o link show type bridge | grep ' br-')"; leftover=1; fi
  if [[ -n ${SMOKE_KEEP_LOGS:-} ]]; then mkdir -p "$SMOKE_KEEP_LOGS"; cp "$RUN"/*.log "$SMOKE_KEEP_LOGS"/ 2>/dev/null || true; fi
  rm -rf "$RUN"
  ((leftover)) && rc=1
  log "$([[ $rc -eq 0 ]] && echo PASSED || echo FAILED) in $(($(date +%s) - start_s)) s (rc=$rc)"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

log "starting dockerd (data-root $CACHE/docker, socket $SOCK)"
dockerd --data-root "$CACHE/docker" --exec-root "$RUN/exec" --pidfile "$RUN/dockerd.pid" --host "unix://$SOCK" \
  --iptables=false --ip6tables=false --bridge=none >"$RUN/dockerd.log" 2>&1 &
dockerd_pid=$!
for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; kill -0 "$dockerd_pid" 2>/dev/null || break; sleep 0.5; done
docker info >/dev/null 2>&1 || { tail -n 20 "$RUN/dockerd.log" >&2; die "dockerd did not come up"; }

# 1. The base image: a minimal bookworm, debootstrapped once and kept in the cached data-root.
BASE=local/debian:bookworm
if ! docker image inspect "$BASE" >/dev/null 2>&1; then
  mirror=$(grep -rhoE '^URIs: *\S+/debian/?$' /etc/apt/sources.list.d/ 2>/dev/null | head -n 1 | awk '{print $2}')
  [[ -n $mirror ]] || mirror=$(grep -rhoE '^deb +\S+/debian/? ' /etc/apt/sources.list 2>/dev/null | head -n 1 | awk '{print $2}')
  mirror=${mirror:-http://deb.debian.org/debian}
  log "debootstrap bookworm from $mirror"
  debootstrap --variant=minbase bookworm "$RUN/rootfs" "$mirror" >"$RUN/debootstrap.log" 2>&1 \
    || { tail -n 20 "$RUN/debootstrap.log" >&2; die "debootstrap failed"; }
  tar -C "$RUN/rootfs" -c . | docker import - "$BASE" >/dev/null
  rm -rf "$RUN/rootfs"
fi

# 2. The tools image (Redis, moto_server): an empty context.
TOOLS=dexfactory-smoke-tools:bookworm
# Behind a TLS-inspecting proxy pip trusts the host's CA bundle (build stages only; not in the final image).
CA_BUNDLE=${PIP_CERT:-/etc/ssl/certs/ca-certificates.crt}
mkdir -p "$RUN/tools-ctx"
[[ -f $CA_BUNDLE ]] && cp "$CA_BUNDLE" "$RUN/tools-ctx/ca-certificates.crt"
log "building $TOOLS"
docker build -q --network host --build-arg "BASE_IMAGE=$BASE" -t "$TOOLS" -f "$REPO/deploy/smoke/Dockerfile.tools" \
  "$RUN/tools-ctx" >"$RUN/build-tools.log" 2>&1 || { tail -n 30 "$RUN/build-tools.log" >&2; die "tools image build failed"; }

# 3. The dexfactory image from a staged context: the files deploy/Dockerfile copies, nothing else (no venv,
#    no data), plus the torch wheel (and its dependencies) and the Menagerie copy in deploy/build-extras/.
CTX=$RUN/ctx
mkdir -p "$CTX/deploy/build-extras/wheels" "$CTX/deploy/build-extras/menagerie"
(cd "$REPO" && git ls-files -z --cached --others --exclude-standard -- pyproject.toml README.md shared services sdk \
  checkpoints deploy/Dockerfile | while IFS= read -r -d '' f; do if [[ -f $f ]]; then printf '%s\0' "$f"; fi; done \
  | tar --null -T - -cf -) | tar -C "$CTX" -x
WHEELS=$CACHE/wheels
if ! ls "$WHEELS"/torch-2.13.0*.whl >/dev/null 2>&1; then
  log "pip download torch==2.13.0 (and its dependencies) into $WHEELS"
  "$PY" -m pip download -q torch==2.13.0 -d "$WHEELS" >"$RUN/pip-download.log" 2>&1 \
    || { tail -n 20 "$RUN/pip-download.log" >&2; die "pip download torch failed"; }
fi
cp -l "$WHEELS"/*.whl "$CTX/deploy/build-extras/wheels/" 2>/dev/null || cp "$WHEELS"/*.whl "$CTX/deploy/build-extras/wheels/"
MENAGERIE=${MENAGERIE_ROOT:-$REPO/../shared/menagerie}
[[ -d $MENAGERIE/shadow_hand ]] || die "no Menagerie copy at $MENAGERIE/shadow_hand (set MENAGERIE_ROOT)"
cp -r "$MENAGERIE/shadow_hand" "$CTX/deploy/build-extras/menagerie/"
[[ -f $CA_BUNDLE ]] && cp "$CA_BUNDLE" "$CTX/deploy/build-extras/ca-certificates.crt"
IMAGE=dexfactory:smoke
log "building $IMAGE (context $(du -sh "$CTX" | cut -f1))"
docker build --network host --build-arg "BASE_IMAGE=$BASE" -t "$IMAGE" -f "$CTX/deploy/Dockerfile" "$CTX" \
  >"$RUN/build.log" 2>&1 || { tail -n 40 "$RUN/build.log" >&2; die "dexfactory image build failed"; }
rm -rf "$CTX"
[[ $(docker image inspect -f '{{.Config.User}}' "$IMAGE") != "" ]] || die "the image runs as root"

# 4. The stack: fresh secrets, free loopback ports, three sim workers.
free_port() { "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
API_PORT=$(free_port) S3_PORT=$(free_port) CONSOLE_PORT=$(free_port)
KEY=$(bash "$REPO/deploy/gen-env.sh" "$RUN/compose.env")
cat >>"$RUN/compose.env" <<ENV
DEXFACTORY_IMAGE=$IMAGE
DEXFACTORY_SMOKE_TOOLS_IMAGE=$TOOLS
DEXFACTORY_API_PORT=$API_PORT
DEXFACTORY_S3_PORT=$S3_PORT
DEXFACTORY_S3_CONSOLE_PORT=$CONSOLE_PORT
DEXFACTORY_S3_PUBLIC_ENDPOINT=127.0.0.1:$S3_PORT
ENV
log "docker-compose up --scale sim-worker=$SIM_WORKERS (API on 127.0.0.1:$API_PORT, S3 on 127.0.0.1:$S3_PORT)"
"${COMPOSE[@]}" up -d --no-build --scale "sim-worker=$SIM_WORKERS" >"$RUN/up.log" 2>&1 \
  || { cat "$RUN/up.log" >&2; die "docker-compose up failed"; }
[[ $(docker ps -aq --filter "label=com.docker.compose.service=store-init" --filter "exited=0" | wc -l) -eq 1 ]] \
  || die "store-init did not exit 0"
services=(redis minio api sim-worker rl-worker bc-worker)
deadline=$(($(date +%s) + ${SMOKE_HEALTH_TIMEOUT_S:-900}))  # a loaded 2-core machine took 6.5 min
while :; do
  unhealthy=()
  for svc in "${services[@]}"; do
    ids=$(docker ps -q --filter "label=com.docker.compose.service=$svc")
    [[ -n $ids ]] || { unhealthy+=("$svc:none"); continue; }
    for id in $ids; do
      health=$(docker inspect -f '{{if .State.Health}}{{.State.Health.Status}}{{else}}no-healthcheck{{end}}' "$id")
      [[ $health == healthy ]] || unhealthy+=("$svc:$health")
    done
  done
  ((${#unhealthy[@]} == 0)) && break
  (($(date +%s) > deadline)) && die "not healthy after ${SMOKE_HEALTH_TIMEOUT_S:-900} s: ${unhealthy[*]}"
  sleep 5
done
[[ $(docker ps -q --filter label=com.docker.compose.service=sim-worker | wc -l) -eq $SIM_WORKERS ]] \
  || die "expected $SIM_WORKERS sim workers"
ss -ltn 2>/dev/null | grep -E ":($API_PORT|$S3_PORT) " | grep -vqE '127\.0\.0\.1:' && die "a port is published beyond 127.0.0.1"
log "all services healthy; submitting a job of $TRAJECTORIES trajectories in shards of 1"

"$PY" "$REPO/deploy/compose_smoke_check.py" "http://127.0.0.1:$API_PORT" "$KEY" "$RUN/download" \
  --trajectories "$TRAJECTORIES" | tee "$RUN/check.json" || die "the job or its dataset check failed"

# Every sim worker ran shards: RQ logs "sim: <job> shard <i> (<job>-shard-<i>)" as it starts one.
per_worker=()
for id in $(docker ps -q --filter label=com.docker.compose.service=sim-worker); do
  n=$(docker logs "$id" 2>&1 | grep -cE 'sim: \S+ shard [0-9]+ \(\S+-shard-[0-9]+\)$' || true)
  per_worker+=("$(docker inspect -f '{{.Name}}' "$id" | sed 's#^/##')=$n")
  ((n > 0)) || { log "shards per worker: ${per_worker[*]}"; die "a sim worker took no shard"; }
done
log "shards per sim worker: ${per_worker[*]}"
# The bucket was created once (by store-init), not by each of the API and the six workers: moto logs each request.
creates=$(docker logs "$(docker ps -q --filter label=com.docker.compose.service=minio)" 2>&1 | grep -c '"PUT /dexfactory HTTP' || true)
((creates == 1)) || die "the bucket was created $creates times"
log "bucket created once (by store-init)"
log "check: $(cat "$RUN/check.json")"

# 6. Optionally a measurement on the running stack (bench/pipeline.py --compose): SMOKE_BENCH_CMD runs with the
#    API's URL and key and a `compose` command for this stack (to rescale the sim workers) in its environment.
if [[ -n ${SMOKE_BENCH_CMD:-} ]]; then
  { echo '#!/usr/bin/env bash'; printf 'export DOCKER_HOST=%q COMPOSE_PROJECT_NAME=%q\n' "$DOCKER_HOST" "$PROJECT";
    printf 'exec'; printf ' %q' "${COMPOSE[@]}"; echo ' "$@"'; } >"$RUN/compose"
  chmod +x "$RUN/compose"
  log "running the measurement: $SMOKE_BENCH_CMD"
  DXF_API_URL="http://127.0.0.1:$API_PORT" DXF_API_KEY="$KEY" DXF_COMPOSE="$RUN/compose" DXF_DOCKER="$DOCKER_BIN" \
    bash -c "$SMOKE_BENCH_CMD" || die "the measurement failed"
fi
