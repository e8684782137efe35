#!/usr/bin/env bash
# The README walkthrough as a script that runs (CI runs it: .ci/run). It starts a real
# server and worker on a fresh SQLite database, uploads a generated part (the demo's blob,
# STL in mm) and the example cell with its pen, submits the main job, polls until it is done,
# downloads the KRL program with `curl -f`, then audits it: the plan search, a rerun from the
# job's snapshot (identical bytes) and the who-did-what log.
#
# Prerequisites: `make install` (the .venv with cellsvc), curl, bash. No jq: JSON fields are
# read with the venv's Python. Usage: examples/walkthrough.sh [--keep]  (keeps the work dir)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${CELLSVC_BIN:-$PWD/.venv/bin}
PY="$BIN/python"
CELLSVC="$BIN/cellsvc"
KEEP=${1:-}
WORK=$(mktemp -d /tmp/cellsvc-walkthrough.XXXXXX)
PORT=$("$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
URL="http://127.0.0.1:$PORT"
export CELLSVC_DATABASE_URL="sqlite:///$WORK/cellsvc.db"
export OPENBLAS_NUM_THREADS=1
PIDS=()
cleanup() {
  rc=$?
  for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
  if [ $rc -ne 0 ]; then
    echo "walkthrough: FAILED (rc=$rc); server log:" >&2; tail -n 30 "$WORK/serve.log" >&2 || true
    echo "worker log:" >&2; tail -n 30 "$WORK/worker.log" >&2 || true
  fi
  if [ "$KEEP" = "--keep" ] || [ $rc -ne 0 ]; then echo "work dir kept: $WORK" >&2
  else rm -rf "$WORK"; fi
  exit $rc
}
trap cleanup EXIT
json() { "$PY" -c 'import json, sys
v = json.load(sys.stdin)
for k in sys.argv[1].split("."):
    v = v[int(k)] if isinstance(v, list) else v[k]
print(v if not isinstance(v, (dict, list)) else json.dumps(v))' "$1"; }
step() { echo; echo "== $*"; }
t0=$(date +%s)

step "database, tokens, server, worker"
"$CELLSVC" db upgrade
TOKEN=$("$CELLSVC" token create --workspace acme --scope submit --name integrator 2>/dev/null)
ADMIN=$("$CELLSVC" token create --workspace acme --scope admin --name auditor 2>/dev/null)
"$CELLSVC" serve --port "$PORT" >"$WORK/serve.log" 2>&1 & PIDS+=($!)
"$CELLSVC" worker --concurrency 1 >"$WORK/worker.log" 2>&1 & PIDS+=($!)
for _ in $(seq 1 120); do curl -fsS "$URL/healthz" >/dev/null 2>&1 && break; sleep 0.25; done
curl -fsS "$URL/healthz"; echo
H="Authorization: Bearer $TOKEN"

step "resources: the example cell (KR8 with a 150 mm pen) and a part (STL, mm)"
"$PY" -c 'import sys; from cellsvc.geometry import generate
sys.stdout.buffer.write(generate.blob().copy().apply_scale(1000.0).export(file_type="stl"))' \
  >"$WORK/blob.stl"
CELL=$(curl -fsS -H "$H" -H 'content-type: application/json' "$URL/v1/cells" \
  -d @examples/cells/kr8_pen.json | json id)
PART=$(curl -fsS -H "$H" "$URL/v1/workpieces" -F name=blob -F units=mm \
  -F "file=@$WORK/blob.stl" | json id)
echo "cell $CELL, workpiece $PART"

step "the main job: a star projected onto the part, KRL out"
JOB=$(curl -fsS -H "$H" -H 'content-type: application/json' -H 'Idempotency-Key: order-17' \
  "$URL/v1/jobs" -d '{"type": "pipeline",
    "payload": {"name": "PART_1", "pattern": {"generate": "star"}, "targets": ["kuka_krl"]},
    "resources": {"cell": {"kind": "cell", "id": "'"$CELL"'"},
                  "workpiece": {"kind": "workpiece", "id": "'"$PART"'"}}}' | json id)
echo "job $JOB"
for _ in $(seq 1 240); do
  J=$(curl -fsS -H "$H" "$URL/v1/jobs/$JOB")
  STATE=$(echo "$J" | json state)
  case "$STATE" in
    succeeded) break ;;
    failed|cancelled) echo "job $STATE: $(echo "$J" | json error)" >&2; exit 1 ;;
  esac
  sleep 0.5
done
[ "$STATE" = succeeded ] || { echo "job still $STATE" >&2; exit 1; }
echo "$J" | json result.summary.cycle_time_s | sed 's/^/cycle time s: /'
curl -fsS -H "$H" "$URL/v1/jobs/$JOB/artifacts" | json items | "$PY" -c \
  'import json, sys; [print(a["name"], a["size"], a["sha256"][:12]) for a in json.load(sys.stdin)]'
(cd "$WORK" && curl -fsS -OJ -H "$H" "$URL/v1/jobs/$JOB/artifacts/PART_1.src" \
            && curl -fsS -OJ -H "$H" "$URL/v1/jobs/$JOB/artifacts/PART_1.dat")
grep -q '^DEF PART_1' "$WORK/PART_1.src" && grep -q '^DEFDAT PART_1' "$WORK/PART_1.dat"
# -f: a missing artifact is an error, not a 404 body saved as a program
if curl -fsS -o "$WORK/nope.src" -H "$H" "$URL/v1/jobs/$JOB/artifacts/NOPE.src" 2>/dev/null; then
  echo "a missing artifact was downloaded" >&2; exit 1
fi
echo "downloaded PART_1.src ($(wc -l <"$WORK/PART_1.src") lines) and PART_1.dat"

step "audit: the plans of this cell, a rerun from the snapshot, who did what"
curl -fsS -H "$H" "$URL/v1/plans?cell=$CELL" | json items.0 | "$PY" -c 'import json, sys
p = json.load(sys.stdin); print(p["job_id"], p["state"], "by", p["submitted_by"]["name"],
      "robot", p["robot"], "tool", p["tool"], "plan", p["plan_hash"][:12])'
export CELLSVC_TOKEN="$TOKEN"
"$CELLSVC" job status "$JOB" --url "$URL"
"$CELLSVC" job rerun "$JOB" --wait --quiet --url "$URL"      # exit 1 unless identical
"$CELLSVC" job fetch "$JOB" -o "$WORK/fetched" --url "$URL" >/dev/null
cmp "$WORK/fetched/PART_1.src" "$WORK/PART_1.src"
curl -fsS -H "Authorization: Bearer $ADMIN" "$URL/v1/audit/events" | json items | "$PY" -c \
  'import json, sys; [print(e["action"], e["subject"][:12], "by", e["token_name"]) for e in json.load(sys.stdin)]'

step "the same without curl: cellsvc job submit (existing cell and part, a circle) --wait"
OUT=$("$CELLSVC" job submit --cell-id "$CELL" --workpiece-id "$PART" --url "$URL" \
  --pattern generate:circle --name PART_2 --no-map --wait --quiet)
echo "$OUT"
JOB2=${OUT%%$'\n'*}                                          # first line: the job id
"$CELLSVC" job fetch "$JOB2" -o "$WORK/part2" --url "$URL"
grep -q '^DEF PART_2' "$WORK/part2/PART_2.src"

echo; echo "walkthrough: OK in $(( $(date +%s) - t0 )) s"
