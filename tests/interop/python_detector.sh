#!/usr/bin/env bash
# Interop check of the cross-language detector protocol, called by tests/interop/run:
#   the real vigil-agent and vigil-sensor (synthetic office, baseline run, 240 frames at 30 fps,
#   320x240) with the Python adapter deploy/detector/vigil_detector.py (iceoryx2 Python bindings,
#   built-in colour model) in place of vigil-sim-detector. Queries and the baseline run go through
#   the `vigil` CLI's control verbs (`vigil queries`, `vigil run start|stop`); the counters are
#   read from the agent's --final-status-json and the detector's exit summary, not from a live
#   status screen, so the check does not depend on how the CLI shows status.
# Asserts: frames in (the detector received frames, rejected none), masks back (it answered the
#   keyframe notices; the agent joined and fused them, rejected no detection for any reason),
#   clusters out (> 0 clusters, for at least two of the colour queries). Timings are printed.
# Usage: python_detector.sh PYTHON BIN_DIR
set -euo pipefail
py=$1
bin=$2
work=$(mktemp -d)
prefix="vigil/interop-pydet-$$-$RANDOM"
pids=()
cleanup() {
  # TERM first (the detector and the agent release their shared memory), then KILL stragglers.
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  for _ in $(seq 1 30); do
    alive=0
    for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
    ((alive)) || break
    sleep 0.1
  done
  for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
fail() {
  echo "python detector interop: FAIL: $*" >&2
  for f in agent.log detector.log sensor.log cli.log; do
    [[ -s "$work/$f" ]] && { echo "--- last lines of $f" >&2; tail -15 "$work/$f" >&2; }
  done
  exit 1
}
wait_for() { # SECONDS COMMAND...: true once COMMAND succeeds
  local deadline=$((SECONDS + $1))
  shift
  until "$@"; do
    ((SECONDS < deadline)) || return 1
    sleep 0.1
  done
}
# The CLI reaches the agent through its HTTP API on a free loopback port.
port=$("$py" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
vigil() { "$bin/vigil" --url "http://127.0.0.1:$port" "$@" 2>>"$work/cli.log"; }
started=$SECONDS

"$bin/vigil-agent" --prefix "$prefix" --record-dir "$work/logs" --data-dir "$work/data" \
  --api-bind "127.0.0.1:$port" --status-interval 0 --final-status-json >"$work/agent.json" 2>"$work/agent.log" &
agent_pid=$!
pids+=("$agent_pid")
agent_up() { vigil status >/dev/null; }
wait_for 20 agent_up || fail "the agent on $prefix did not answer"

VIGIL_DETECTOR_LOG=info "$py" deploy/detector/vigil_detector.py --prefix "$prefix" --log-every 0 \
  >"$work/detector.json" 2>"$work/detector.log" &
detector_pid=$!
pids+=("$detector_pid")
# The sensor starts once the detector listens, so every keyframe notice reaches it.
detector_ready() {
  kill -0 "$detector_pid" 2>/dev/null || fail "the Python detector exited during start-up"
  grep -q "python detector ready" "$work/detector.log"
}
wait_for 30 detector_ready || fail "the Python detector did not start within 30 s"

queries=("red things" "green things" "blue things" "yellow things")
vigil queries "${queries[@]}" >/dev/null || fail "vigil queries"
vigil run start --baseline --site interop-office >/dev/null || fail "vigil run start"
t0=$SECONDS
"$bin/vigil-sensor" --prefix "$prefix" --source world:office:baseline --frames 240 --fps 30 \
  --width 320 --height 240 --wait-for-subscriber 10 >"$work/sensor.json" 2>"$work/sensor.log" ||
  fail "vigil-sensor exited with status $?"
sensor_s=$((SECONDS - t0))
# The last answers arrive within milliseconds; wait (bounded) until the agent has settled every
# keyframe (joined or expired). `vigil status --json` is only a wait condition here.
settled() {
  vigil status --json | "$py" -c '
import json, sys
s = json.load(sys.stdin)
c = {e["name"]: e["count"] for e in s["counters"]}
sys.exit(0 if s["keyframes"] > 0 and c.get("join_joined", 0) + c.get("join_expired", 0) >= s["keyframes"] else 1)'
}
wait_for 10 settled || echo "python detector interop: the agent had not settled every keyframe after 10 s"
vigil run stop >/dev/null || fail "vigil run stop"

kill -TERM "$detector_pid" || true
wait "$detector_pid" || fail "the Python detector exited with status $? on SIGTERM"
kill -TERM "$agent_pid" || true
wait "$agent_pid" || fail "the agent exited with status $? on SIGTERM"
pids=()

"$py" - "$work/agent.json" "$work/detector.json" "$work/sensor.json" "$sensor_s" "$((SECONDS - started))" "${queries[@]}" <<'EOF' || fail "counters"
import json, sys
agent_f, det_f, sensor_f, sensor_s, total_s, *queries = sys.argv[1:]

def last_json(path):
    lines = [l for l in open(path) if l.lstrip().startswith("{")]
    return json.loads(lines[-1]) if lines else {}

a, d, s = last_json(agent_f), last_json(det_f), last_json(sensor_f)
if not a or not d or not s:
    sys.exit("missing summary: agent %s, detector %s, sensor %s" % (bool(a), bool(d), bool(s)))
ac = {e["name"]: e["count"] for e in a["counters"]}
dc = d["counters"]
rejected = {k: v for k, v in ac.items() if k.startswith("detection_rejected_")}
voxel_clusters = {q["query"]: q["clusters"] + q["retired_clusters"] for q in a["fusion"]}
per_query = {q: 0 for q in voxel_clusters}
for c in a["clusters"]:
    per_query[c["query"]] = per_query.get(c["query"], 0) + 1
print("python detector interop: sensor published %d frames in %s s" % (s["frames_published"], sensor_s))
print("python detector interop: agent frames received %d, rejected %d, lost %d, keyframes %d, "
      "joined %d, expired %d, detections fused %d, detection rejects %s"
      % (a["frames_received"], sum(e["count"] for e in a["frames_rejected"]), a["frames_lost"],
         a["keyframes"], ac.get("join_joined", 0), ac.get("join_expired", 0),
         ac.get("detections_fused", 0), rejected))
print("python detector interop: detector frames received %d, rejected %d, keyframes %d, published %d, "
      "frame gone %d, no frame %d, model errors %d, output rejected %d, rejects %s"
      % (dc["frames_received"], dc["frames_rejected"], dc["keyframes_received"],
         dc["detections_published"], dc["keyframes_frame_gone"], dc["keyframes_no_frame"],
         dc["model_errors"], dc["model_output_rejected"], dc["rejects"]))
print("python detector interop: colour model %.1f ms per keyframe (mean), %.1f ms max [reported, not asserted]"
      % (dc["model_time_ms_total"] / max(1, dc["detections_published"]), dc["model_time_ms_max"]))
print("python detector interop: clusters %d (listed per query %s; voxel clusters before the "
      "hypothesis filter %s); run %s; total %s s"
      % (a["clusters_total"], per_query, voxel_clusters, (a.get("run") or {}).get("name"), total_s))
fail = []
if dc["frames_received"] == 0 or dc["frames_rejected"] != 0:
    fail.append("frames in: the detector received %d frames, rejected %d" % (dc["frames_received"], dc["frames_rejected"]))
for k in ("keyframes_rejected", "query_sets_rejected", "model_errors", "model_output_rejected",
          "publish_failures", "receive_errors", "keyframes_checksum", "keyframes_crc_mismatch"):
    if dc[k] != 0:
        fail.append("detector %s = %d" % (k, dc[k]))
if dc["query_sets_received"] == 0:
    fail.append("the detector never received the query set")
if a["keyframes"] == 0:
    fail.append("the agent kept no keyframe")
if any(rejected.values()):
    fail.append("the agent rejected detections: %s" % rejected)
joined = ac.get("join_joined", 0)
if ac.get("detections_fused", 0) != joined or joined * 10 < a["keyframes"] * 9:
    fail.append("masks back: %d of %d keyframes joined, %d fused" % (joined, a["keyframes"], ac.get("detections_fused", 0)))
if dc["detections_published"] < joined:
    fail.append("the agent joined more answers (%d) than the detector sent (%d)" % (joined, dc["detections_published"]))
if a["clusters_total"] == 0:
    fail.append("clusters out: no cluster")
if sorted(voxel_clusters) != sorted(queries):
    fail.append("the agent's fusion maps %s are not the queries %s" % (sorted(voxel_clusters), sorted(queries)))
with_clusters = [q for q, n in per_query.items() if n > 0]
if len(with_clusters) < 2:
    fail.append("clusters out: only %s of the colour queries have clusters" % with_clusters)
if fail:
    sys.exit("; ".join(fail))
EOF
echo "python detector interop: OK"
