#!/usr/bin/env bash
# The compose test: build every image and run the project's docker-compose.yml for real.
#
# No Docker engine runs on our CI machines, so this drives Debian's podman (runc, cgroupfs)
# through its Docker-compatible API socket with Debian's docker-compose. docker-compose.local.yml
# only swaps in what such a machine cannot pull (the router image, built from the project's
# own router); the base image comes from Debian packages (mmdebstrap) and pip finds torch in
# this machine's local index, both through build arguments (docker/base.Dockerfile).
#
# Checks: up and healthy; `grasp status`, `snapshot` and a pick of each object from the
# operator container; the served detector image holds no training package; the paper's
# Acquisition across containers (acquire, retrain-angle, hot-reload: the operator's container
# shares no disk with the angle container, so the checkpoint travels as bytes on the bus; the
# served model id changes and a pick succeeds after it); the detector swapped for the classic one; the detector crashed (its
# process SIGKILLed from the host) and brought back by the restart policy; two detector
# replicas; `down` within 10 s with no container killed. All of it on the SECURE DEFAULT
# (no override but the local router image): grasp-certs makes the certificates on first start
# and keeps them on every later start (the CA is the same at the end), the router refuses
# plain TCP, `grasp-operator status` works with no flag, and least privilege holds (each
# container mounts only its own identity's volume and sees only its files; the detector's
# cannot read the planner's key and finds no planner file anywhere). Then the open bus by
# name (docker-compose.open.yml): up, healthy, status over plain TCP, the warning printed.
# Last line: a JSON summary.
# Everything runs on container networks this test creates; it stops only what it started.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
CACHE=${GRASP_COMPOSE_CACHE:-$HOME/.cache/zgrasp-compose}
RUN=$(mktemp -d /tmp/zgrasp-compose.XXXXXX)
PROJECT=zgrasp-test-$$
mkdir -p "$CACHE"
log() { echo "test-compose: $*" >&2; }
now() { date +%s.%N; }
since() { python3 -c "print(round($(now) - $1, 1))"; }

# --- what it needs --------------------------------------------------------------------------
need=()
for pkg in podman runc mmdebstrap docker-compose containernetworking-plugins \
  golang-github-containernetworking-plugin-dnsname; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  log "installing ${need[*]}"
  apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null
fi
# runc (crun fails on hybrid cgroups here) and rlimits within this shell's hard limits
nofile=$(ulimit -Hn); nproc=$(ulimit -Hu)
[ "$nofile" = unlimited ] && nofile=65536
[ "$nproc" = unlimited ] && nproc=16384
[ "$nofile" -gt 16384 ] && nofile=16384
[ "$nproc" -gt 16384 ] && nproc=16384
cat >"$RUN/containers.conf" <<EOF
[containers]
default_ulimits = ["nofile=$nofile:$nofile", "nproc=$nproc:$nproc"]
[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
EOF
export CONTAINERS_CONF=$RUN/containers.conf

# --- images ---------------------------------------------------------------------------------
store=/var/lib/containers; [ -d "$store" ] || store=/var/lib
free_gb=$(( $(df -Pk "$store" | awk 'NR==2 {print $4}') / 1024 / 1024 ))
if [ "$free_gb" -lt 15 ]; then  # the base layer alone is ~7 GB here, and a commit needs twice
  log "only ${free_gb} GB free under $store: the images need about 15 GB"
  exit 1
fi
t_build=$(now)
if ! podman image exists zgrasp/debian-python:bookworm; then
  log "base rootfs from Debian packages (mmdebstrap)"
  mmdebstrap --quiet --variant=minbase \
    --include=python3,python3-venv,python3-pip,ca-certificates,libegl1,libegl-mesa0,libgl1,libgles2,libglib2.0-0,procps \
    bookworm "$CACHE/rootfs.tar"
  podman import --quiet --change 'CMD ["/bin/bash"]' "$CACHE/rootfs.tar" zgrasp/debian-python:bookworm >/dev/null
  rm -f "$CACHE/rootfs.tar"
fi
# where this machine's pip finds torch (pip config), mounted read-only into the build
mounts=(); pipargs=""
for d in /opt/pypi /opt/pypi-more /opt/wheels; do
  [ -d "$d" ] && mounts+=(-v "$d:$d:ro")
done
[ -d /opt/pypi/simple ] && pipargs="--extra-index-url file:///opt/pypi/simple"
[ -d /opt/wheels ] && pipargs="$pipargs --find-links /opt/wheels"
torch_index=https://download.pytorch.org/whl/cpu
[ -d /opt/pypi-more/simple/torch ] && torch_index=file:///opt/pypi-more/simple
ca=/etc/ssl/certs/ca-certificates.crt
build() {  # build FILE TAG [extra podman args]
  local file=$1 tag=$2; shift 2
  log "building $tag"
  podman build --quiet --format docker -f "$file" -t "$tag" "$@" . >"$RUN/build-${tag//[\/:]/_}.log" 2>&1 || {
    tail -30 "$RUN/build-${tag//[\/:]/_}.log" >&2; return 1; }
}
build docker/base.Dockerfile zgrasp/base:0.1.0 \
  --build-arg BASE=zgrasp/debian-python:bookworm --build-arg "TORCH_INDEX_URL=$torch_index" \
  --build-arg "PIP_EXTRA_ARGS=$pipargs" --build-arg "PIP_CERT=$ca" -v "$ca:$ca:ro" "${mounts[@]}"
build docker/router.Dockerfile zgrasp/router:0.1.0
for s in sim detector angle planner operator; do
  build "services/$s/Dockerfile" "zgrasp/grasp-$s:0.1.0"
done
build_s=$(since "$t_build")

# --- the engine's Docker API ----------------------------------------------------------------
podman system service --time=0 "unix://$RUN/podman.sock" >"$RUN/podman-service.log" 2>&1 &
SERVICE_PID=$!
export DOCKER_HOST=unix://$RUN/podman.sock COMPOSE_PROJECT_NAME=$PROJECT
for _ in $(seq 100); do [ -S "$RUN/podman.sock" ] && break; sleep 0.1; done
compose() { docker-compose -f docker-compose.yml -f docker-compose.local.yml "$@"; }
# (ocompose adds docker-compose.open.yml after these, so its router command wins)
ocompose() { compose -f docker-compose.open.yml "$@"; }
cleanup() {  # -v: the certificate volumes too
  compose --profile classic --profile cli down -v --timeout 10 >/dev/null 2>&1 || true
  kill "$SERVICE_PID" 2>/dev/null || true
  wait "$SERVICE_PID" 2>/dev/null || true
  rm -rf "$RUN"
}
trap cleanup EXIT
ctrs() { podman ps -q --filter "label=com.docker.compose.project=$PROJECT" "$@"; }
ctr_of() { podman ps -q --filter "label=com.docker.compose.project=$PROJECT" \
  --filter "label=com.docker.compose.service=$1"; }
wait_healthy() {  # every running container of the project healthy, within $1 s
  local deadline=$(( $(date +%s) + $1 )) c ok
  while :; do
    ok=1
    for c in $(ctrs); do podman healthcheck run "$c" >/dev/null 2>&1 || ok=0; done
    [ "$ok" = 1 ] && [ -n "$(ctrs)" ] && return 0
    [ "$(date +%s)" -gt "$deadline" ] && { log "not healthy after $1 s"; podman ps -a >&2; return 1; }
    sleep 2
  done
}
orun() { compose run --rm -T --no-deps "$@"; }  # the init ran at `up` (it would run again)
grasp() { orun grasp-operator "$@"; }
pick() { grasp --json pick "$1" --no-place 2>>"$RUN/picks.err" | tail -1 |
  python3 -c "import json,sys; d=json.load(sys.stdin); print('true' if d.get('success') else 'false')"; }

# --- up, status, snapshot, picks ------------------------------------------------------------
mkdir -p out/compose && chmod 0777 out/compose  # the operator image runs as uid 10001
t_up=$(now)
compose up -d --no-build >&2
wait_healthy 240
up_s=$(since "$t_up")
certs_log=$(compose logs --no-color grasp-certs 2>&1)
log "init: $(echo "$certs_log" | grep -o 'grasp-certs: .*' | tail -1)"
# the operator's first command as the README has it: no flag (the init runs again, keeps all)
status_ok=false
compose run --rm -T grasp-operator status >&2 && status_ok=true
ca_sum() { orun --entrypoint sha256sum grasp-operator /certs/ca.pem | cut -c1-64; }
ca0=$(ca_sum)
# plain TCP to the secure router is refused (exit 3: the bus did not answer)
plain_refused=false; code=0
orun -e GRASP_SECURE_DIR= -e GRASP_ZENOH_CONNECT=tcp/zenoh:7447 \
  grasp-operator --connect-timeout 3 status >/dev/null 2>&1 || code=$?
[ "$code" = 3 ] && plain_refused=true
router_secure=false
# (logs read whole first: `logs | grep -q` fails under pipefail when grep stops early)
router_log=$(compose logs --no-color zenoh 2>&1 || true)
grep -q "secure: TLS + mTLS" <<<"$router_log" && router_secure=true
secure_default=false
if [ "$status_ok" = true ] && [ "$plain_refused" = true ] && [ "$router_secure" = true ] &&
  grep -q "made a new CA" <<<"$certs_log"; then secure_default=true; fi
log "secure default: $secure_default (status $status_ok, plain TCP refused $plain_refused, router $router_secure)"

# --- least privilege: each container its own identity's volume and files, nothing else ------
least_privilege_ok=true
expect_files() {  # the files an identity's /certs holds (grasp_operator.certs_init.files_of)
  local own="ca.pem $1.key $1.password $1.pem"
  [ "$1" = router ] && own="$own access_control.json5 usrpwd.txt zenohd.json5"
  echo "$own" | tr ' ' '\n' | sort | tr '\n' ' '
}
for c in $(ctrs); do
  svc=$(podman inspect -f '{{index .Config.Labels "com.docker.compose.service"}}' "$c")
  ident=${svc#grasp-}; ident=${ident%-classic}; [ "$svc" = zenoh ] && ident=router
  vols=$(podman inspect -f '{{range .Mounts}}{{.Name}} {{end}}' "$c" | tr ' ' '\n' | grep _certs || true)
  files=$(podman exec --user 0 "$c" ls -A /certs | sort | tr '\n' ' ')
  if [ "$vols" != "${PROJECT}_certs-$ident" ] || [ "$files" != "$(expect_files "$ident")" ]; then
    log "least privilege: $svc mounts [$vols] and sees [$files]"; least_privilege_ok=false
  fi
done
det=$(ctr_of grasp-detector)
if podman exec "$det" cat /certs/planner.key >/dev/null 2>&1; then
  log "least privilege: the detector's container read the planner's key"; least_privilege_ok=false
fi
found=$(podman exec --user 0 "$det" find / \( -path /proc -o -path /sys \) -prune -o \
  \( -name 'planner.key' -o -name 'planner.pem' -o -name 'planner.password' -o -name usrpwd.txt \) \
  -print 2>/dev/null || true)
[ -z "$found" ] || { log "least privilege: the detector's container holds $found"; least_privilege_ok=false; }
log "least privilege: $least_privilege_ok"
# the operator image runs every `grasp` command: each one's code imports, certs runs offline
orun --entrypoint python grasp-operator -c "import grasp_operator.acquire, grasp_operator.certs_init, \
grasp_operator.bench.pick, grasp_operator.bench.faults, grasp_operator.certs, grasp_angle.train" >&2
# the served detector image holds what serves, not what trains (grasp_detector_train)
detector_no_train=false
if podman run --rm --entrypoint python zgrasp/grasp-detector:0.1.0 -c "import grasp_detector.service" >&2 &&
  ! podman run --rm --entrypoint python zgrasp/grasp-detector:0.1.0 -c "import grasp_detector_train" 2>/dev/null; then
  detector_no_train=true
fi
log "served detector image without grasp_detector_train: $detector_no_train"
grasp certs --out /tmp/certs >/dev/null
grasp snapshot /work/out/compose/frame.png >&2
[ -s out/compose/frame.png ]
declare -A picks
i=0
for obj in cylinder parallelepiped toroid; do
  grasp reset --seed $((7100 + i)) >/dev/null
  picks[$obj]=$(pick "$obj"); i=$((i + 1))
  log "pick $obj: ${picks[$obj]}"
done
# the audit (issue 32): every motion and reset above is listed with who sent it; in secure
# mode an execute's entry names the one identity the access control lets send it
audit_ok=false
grasp --json audit --since 3600 >"$RUN/audit.json" 2>>"$RUN/audit.err" &&
  python3 - "$RUN/audit.json" <<'EOF3' && audit_ok=true
import json, sys
r = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
by = {}
for e in r["entries"]:
    by.setdefault((e["service"], e["action"]), []).append(e)
ex, rs = by.get(("sim", "execute"), []), by.get(("sim", "reset"), [])
print(f"test-compose: audit {len(r['entries'])} entries, {len(ex)} executes, {len(rs)} resets, "
      f"unanswered {r['unanswered']}", file=sys.stderr)
assert ex and all(e["acl"] == ["planner"] and e["caller"] for e in ex), ex[:1]
assert len(rs) >= 3 and any("grasp reset" in " ".join(e["caller"]) for e in rs), rs[:1]
assert not r["unanswered"], r["unanswered"]
EOF3
log "audit: $audit_ok"

# --- Acquisition across containers: acquire, retrain-angle, hot-reload by bytes -------------
# The shipped model is already within about 0.3 deg on acquired crops, so whether a short
# fine-tune beats it is a coin flip; as tests/test_acquisition.py does, a weak model (10
# epochs from scratch on the acquired crops) is served first, by bytes over the bus, and
# retrain-angle must then fine-tune it into a better one. The shipped weights are put back
# (by bytes) before the next checks.
ANGLE_PY='
import sys
from pathlib import Path
import zenoh
from grasp_bus import keys
from grasp_bus.messages import WeightsReply, WeightsRequest
from grasp_operator.acquire import reload_everywhere
from grasp_runtime.client import call
from grasp_runtime.config import make_config
s = zenoh.open(make_config(connect_timeout=10))
try:
    if sys.argv[1] == "served":  # the served rgb model id; its checkpoint saved to argv[2]
        rep = call(s, keys.ANGLE_WEIGHTS, WeightsRequest(input="rgb"), WeightsReply, 10)
        if len(sys.argv) > 2:
            Path(sys.argv[2]).write_bytes(rep.checkpoint)
        print(rep.model)
    else:  # serve the checkpoint file argv[2] on every replica, its bytes in the request
        print(next(iter(reload_everywhere(s, Path(sys.argv[2]), "rgb", 60).values())).model)
finally:
    s.close()
'
angle() { orun --entrypoint python grasp-operator -c "$ANGLE_PY" "$@" 2>>"$RUN/angle.err" | tail -1; }
acq=/work/out/compose/acq
retrain_ok=false; retrain_pick=false; shipped=""; weak=""; retrained=""; restored=""
t_retrain=$(now)
rm -rf out/compose/acq
if shipped=$(angle served /work/out/compose/shipped_rgb.pt) &&
  grasp --json acquire --n 40 --test 20 --seed 61000 --out "$acq/data" --no-progress >"$RUN/acquire.json" &&
  orun --entrypoint python grasp-operator -m grasp_angle.train --input rgb \
    --epochs 10 --data "$acq/data" --out "$acq/weak" --export "$acq/weak_rgb.pt" --no-progress >&2 &&
  weak=$(angle reload "$acq/weak_rgb.pt") &&
  grasp --json retrain-angle --data "$acq/data" --epochs 30 --out "$acq/run" >"$RUN/retrain.json"; then
  retrained=$(angle served) || true
  grasp reset --seed 7050 >/dev/null
  retrain_pick=$(pick cylinder) || true
  python3 - "$RUN/retrain.json" "$shipped" "$weak" "$retrained" "$retrain_pick" <<'EOF2' && retrain_ok=true
import json, sys
r = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
shipped, weak, now, picked = sys.argv[2:6]
print(f"test-compose: served {shipped} -> weak {weak} -> retrained {now} "
      f"(val MAE {r['val_mae_deg']} < {r['served_val_mae_deg']} deg), sha256 {r['sha256'][:12]}, "
      f"pick after it: {picked}", file=sys.stderr)
assert r["ok"] and r["previous"] == weak != shipped, r
assert now == r["model"] != weak and r["val_mae_deg"] < r["served_val_mae_deg"], r
assert len(r["sha256"]) == 64 and picked == "true"
EOF2
fi
[ -f out/compose/shipped_rgb.pt ] && { restored=$(angle reload /work/out/compose/shipped_rgb.pt) || true; }
[ "$restored" = "$shipped" ] || { log "the shipped angle model was not restored ($restored)"; retrain_ok=false; }
retrain_s=$(since "$t_retrain")
log "retrain across containers: $retrain_ok in $retrain_s s"

# --- swap the detector for the classic one, as the README says --------------------------------
compose stop grasp-detector >&2
compose --profile classic up -d --no-build grasp-detector-classic >&2
wait_healthy 120
grasp reset --seed 7200 >/dev/null
swap_ok=$(pick toroid)
compose --profile classic stop grasp-detector-classic >&2
compose --profile classic rm -f grasp-detector-classic >&2
compose up -d --no-build grasp-detector >&2
wait_healthy 120

# --- a crash: the detector's process killed from the host; the restart policy brings it back -
det=$(ctr_of grasp-detector)
restarts0=$(podman inspect -f '{{.RestartCount}}' "$det")
kill -9 "$(podman inspect -f '{{.State.Pid}}' "$det")"
restart_ok=false
for _ in $(seq 90); do
  sleep 2
  r=$(podman inspect -f '{{.RestartCount}}' "$det" 2>/dev/null || echo 0)
  if [ "$r" -gt "$restarts0" ] && podman healthcheck run "$det" >/dev/null 2>&1; then
    grasp reset --seed 7300 >/dev/null
    restart_ok=$(pick cylinder)
    break
  fi
done
log "restart after a crash: $restart_ok"

# --- two detector replicas --------------------------------------------------------------------
compose up -d --no-build --scale grasp-detector=2 >&2
wait_healthy 120
replicas_ok=true
for k in 0 1; do
  grasp reset --seed $((7400 + k)) >/dev/null
  [ "$(pick parallelepiped)" = true ] || replicas_ok=false
done
n_det=$(ctr_of grasp-detector | wc -l)
[ "$n_det" = 2 ] || replicas_ok=false
# every `up` above ran the init again: it kept the certificates
certs_kept=false
[ "$(ca_sum)" = "$ca0" ] && [ -n "$ca0" ] && certs_kept=true
log "certificates kept across $(compose logs --no-color grasp-certs 2>&1 | grep -c 'kept the CA') reruns: $certs_kept"

# --- down: within 10 s of SIGTERM, none killed ------------------------------------------------
ids=$(ctrs)
t_down=$(now)
compose stop --timeout 10 >&2
down_s=$(since "$t_down")
killed=0
for c in $ids; do
  code=$(podman inspect -f '{{.State.ExitCode}}' "$c")
  name=$(podman inspect -f '{{.Name}}' "$c")
  log "$name exited with $code"
  [ "$code" = 137 ] && killed=$((killed + 1))
done
compose down --timeout 10 >&2
left=$(ctrs -a | wc -l)

# --- the open bus, only by name: docker-compose.open.yml ----------------------------------------
ocompose up -d --no-build >&2
open_ok=false
if wait_healthy 240 && ocompose run --rm -T grasp-operator status >&2; then
  open_certs_log=$(ocompose logs --no-color grasp-certs 2>&1 || true)
  open_router_log=$(ocompose logs --no-color zenoh 2>&1 || true)
  grep -q "OPEN bus" <<<"$open_certs_log" && grep -q "OPEN bus" <<<"$open_router_log" &&
    open_ok=true
fi
log "open override: $open_ok"
ocompose down -v --timeout 10 >&2

sizes=$(for t in base router grasp-sim grasp-detector grasp-angle grasp-planner grasp-operator; do
  img=zgrasp/$t:0.1.0
  printf '"%s": %s,' "$t" "$(podman image inspect -f '{{.Size}}' "$img" | python3 -c 'import sys; print(round(int(sys.stdin.read())/1e6))')"
done)
python3 - "$build_s" "$up_s" "$down_s" "$swap_ok" "$restart_ok" "$replicas_ok" "$killed" "$left" \
  "${picks[cylinder]}" "${picks[parallelepiped]}" "${picks[toroid]}" "{${sizes%,}}" \
  "$secure_default" "$plain_refused" "$retrain_ok" "$retrain_s" "$detector_no_train" \
  "$least_privilege_ok" "$certs_kept" "$open_ok" "$audit_ok" <<'EOF'
import json, sys
a = sys.argv[1:]
picks = {"cylinder": a[8] == "true", "parallelepiped": a[9] == "true", "toroid": a[10] == "true"}
out = {
    "images": json.loads(a[11]),
    "build_s": float(a[0]), "up_s": float(a[1]), "picks": picks,
    "swap_ok": a[3] == "true", "restart_ok": a[4] == "true", "replicas_ok": a[5] == "true",
    "down_s": float(a[2]), "killed": int(a[6]), "left_running": int(a[7]),
    "secure_default": a[12] == "true", "secure_plain_tcp_refused": a[13] == "true",
    "secure_pick_ok": all(picks.values()),  # every pick above ran on the secure default
    "least_privilege_ok": a[17] == "true", "certs_kept": a[18] == "true",
    "open_override_ok": a[19] == "true",
    "retrain_ok": a[14] == "true", "retrain_s": float(a[15]),
    "detector_image_without_training": a[16] == "true",
    "audit_ok": a[20] == "true",
}
ok = (all(picks.values()) and out["swap_ok"] and out["restart_ok"] and out["replicas_ok"]
      and out["retrain_ok"] and out["detector_image_without_training"]
      and out["down_s"] < 10 and out["killed"] == 0 and out["left_running"] == 0
      and out["secure_default"] and out["secure_plain_tcp_refused"]
      and out["least_privilege_ok"] and out["certs_kept"] and out["open_override_ok"]
      and out["audit_ok"])
print(json.dumps({"ok": ok, **out}))
sys.exit(0 if ok else 1)
EOF
