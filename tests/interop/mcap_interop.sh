#!/usr/bin/env bash
# Interop check of the run logs (MCAP), called by tests/interop/run:
#   1. a recorded run (sensor world:office:change1 + simulated detector + agent with queries,
#      baseline run started and stopped with the `vigil` CLI) decodes on every channel with
#      the Python reference readers (tests/interop/mcap_check.py finished);
#   2. tests/interop/mcap_doctor.py (a Python port of `mcap doctor` with the spec's structural
#      rules) reports no error on it, and so does `mcap doctor` (mcap-cli) when installed;
#   3. a patrol judged by a VLM (tests/interop/ollama_loopback.py, Ollama's wire format on
#      loopback: no model runs here) reads the same way, its verdicts and VLM exchanges valid
#      under their channels' JSON Schemas (mcap_check.py patrol);
#   4. a run whose agent is SIGKILLed: NonSeekingReader reads exactly the messages of
#      the closed chunks (as counted by `vigil logs check --json`), mcap_doctor.py reports
#      errors on it, `vigil logs recover`
#      rewrites it, and the recovered file reads whole with a seeking reader and passes
#      mcap_doctor.py (and `mcap doctor` when installed).
# Usage: mcap_interop.sh PYTHON BIN_DIR (KEEP_WORK=1 keeps the logs, agent logs and status files)
set -euo pipefail
py=$1
bin=$2
mcap_tool=${VIGIL_MCAP_CLI:-$(command -v mcap || true)}
work=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  if [[ -n "${KEEP_WORK:-}" ]]; then echo "mcap interop: work folder kept: $work" >&2; else rm -rf "$work"; fi
}
trap cleanup EXIT

# A free loopback port for the agent's HTTP API (the CLI's way in).
free_port() {
  "$py" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

wait_agent() {
  for _ in $(seq 1 100); do
    "$bin/vigil" --url "$1" status >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  echo "mcap interop: the agent on $1 did not come up" >&2
  return 1
}

# agent PREFIX DIR [AGENT ARGS...]: agent + detector with the queries set; sets url, agent_pid and
# detector_pid.
agent() {
  local prefix=$1 dir=$2 port
  shift 2
  port=$(free_port)
  url="http://127.0.0.1:$port"
  # INFO: the run log records the agent's log lines (foxglove.Log) after this filter.
  RUST_LOG=info "$bin/vigil-agent" --prefix "$prefix" --record-dir "$dir" --status-interval 0 \
    --api-bind "127.0.0.1:$port" "$@" >/dev/null 2>"$dir.agent.log" &
  agent_pid=$!
  pids+=("$agent_pid")
  wait_agent "$url"
  RUST_LOG=warn "$bin/vigil-sim-detector" --prefix "$prefix" >/dev/null &
  detector_pid=$!
  pids+=("$detector_pid")
  "$bin/vigil" --url "$url" queries "small items" electronics "general clutter" >/dev/null
}

# sensor PREFIX SOURCE FRAMES [background]: the sensor's frames into the started run (waited for,
# plus 2 s for the last detections, unless `background`); sets sensor_pid.
sensor() {
  RUST_LOG=warn "$bin/vigil-sensor" --prefix "$1" --source "$2" --frames "$3" \
    --fps 30 --width 320 --height 240 --wait-for-subscriber 10 >/dev/null &
  sensor_pid=$!
  pids+=("$sensor_pid")
  if [[ "${4:-}" != background ]]; then
    wait "$sensor_pid"
    sleep 2
  fi
}

# record PREFIX DIR FRAMES [background]: agent + detector + sensor with a started baseline run;
# leaves the agent running (and the sensor too with `background`).
record() {
  agent "$1" "$2"
  "$bin/vigil" --url "$url" run start --baseline --site office >/dev/null
  sensor "$1" world:office:change1 "$3" "${4:-}"
}

# doctor FILE: tests/interop/mcap_doctor.py (our port of `mcap doctor` plus the spec's structural
# rules) always, and the real `mcap doctor` too when installed; no error allowed, warnings printed.
doctor() {
  local out status=0
  out=$("$py" tests/interop/mcap_doctor.py "$1" 2>&1) || status=$?
  # Warnings, then errors, then the summary line: the first 30 and the last 5 lines (awk reads
  # everything, so no SIGPIPE under pipefail).
  printf '%s\n' "$out" | awk '{ l[NR] = $0 } END { for (i = 1; i <= NR; i++)
    if (i <= 30 || i > NR - 5) print "  " l[i]; else if (i == 31) print "  ... " (NR - 35) " lines left out" }'
  if ((status != 0)); then
    echo "mcap interop: FAIL: mcap_doctor.py $(basename "$1") (status $status)" >&2
    return 1
  fi
  echo "mcap interop: mcap_doctor.py $(basename "$1") OK"
  if [[ -n "$mcap_tool" ]]; then
    out=$("$mcap_tool" doctor "$1" 2>&1) || { printf '%s\n' "$out"; echo "mcap interop: FAIL: mcap doctor $1" >&2; return 1; }
    printf '%s\n' "$out" | tail -3
    echo "mcap interop: mcap doctor $(basename "$1") OK"
  else
    echo "mcap interop: the real mcap doctor not run (mcap-cli not installed; set VIGIL_MCAP_CLI)"
  fi
}

info() {
  if [[ -n "$mcap_tool" ]]; then "$mcap_tool" info "$1"; else "$py" tests/interop/mcap_info.py "$1"; fi
}

echo "mcap interop: recording a finished run"
record "vigil/interop-mcap-a-$$" "$work/a" 240
"$bin/vigil" --url "$url" run stop >/dev/null
kill -TERM "$agent_pid" "$detector_pid"
wait "$agent_pid" || { echo "mcap interop: FAIL: agent exit status $?" >&2; exit 1; }
finished=$(ls "$work"/a/*.mcap)
"$bin/vigil" logs check "$finished"
info "$finished"
"$py" tests/interop/mcap_check.py finished "$finished"
doctor "$finished"

echo "mcap interop: a patrol judged by a loopback Ollama (every assessed cluster asked)"
vlm_port=$(free_port)
"$py" tests/interop/ollama_loopback.py "$vlm_port" 2>"$work/ollama.log" &
vlm_pid=$!
pids+=("$vlm_pid")
mkdir -p "$work/c"
# Every assessed cluster goes to the VLM, so the log holds its exchanges and VLM verdicts.
printf '[change]\nprefilter_skips_vlm = false\n' >"$work/vlm.toml"
agent "vigil/interop-mcap-c-$$" "$work/c" --config "$work/vlm.toml" --data-dir "$work/c.data" \
  --vlm-provider ollama --vlm-url "http://127.0.0.1:$vlm_port" --vlm-model llava
"$bin/vigil" --url "$url" run start --baseline --site office >/dev/null
sensor "vigil/interop-mcap-c-$$" world:office:baseline 240
"$bin/vigil" --url "$url" run stop >/dev/null
"$bin/vigil" --url "$url" run start --patrol --site office >/dev/null
sensor "vigil/interop-mcap-c-$$" world:office:change1 240
"$bin/vigil" --url "$url" run stop >/dev/null
# The verdicts come after the stop: wait until no cluster is a candidate and the VLM has
# answered every job (its queue empty, nothing in flight).
for _ in $(seq 1 180); do
  left=$( ("$bin/vigil" --url "$url" --json clusters; "$bin/vigil" --url "$url" --json status) |
    "$py" -c 'import json,sys
d = json.JSONDecoder(); t = sys.stdin.read(); c, i = d.raw_decode(t); s, _ = d.raw_decode(t[i:].lstrip())
print(sum(x["verdict"] == "candidate" for x in c["clusters"]) + s["vlm"]["queue_depth"] + s["vlm"]["in_flight"])')
  [[ "$left" == 0 ]] && break
  sleep 1
done
if [[ "$left" != 0 ]]; then
  echo "mcap interop: FAIL: $left candidates and VLM jobs of the patrol left after 180 s" >&2
  exit 1
fi
"$bin/vigil" --url "$url" --json status >"$work/c.status.json"
kill -TERM "$agent_pid" "$detector_pid"
wait "$agent_pid" || { echo "mcap interop: FAIL: agent exit status $?" >&2; exit 1; }
kill -TERM "$vlm_pid"
wait "$vlm_pid" || true
sed 's/^/  /' "$work/ollama.log"
patrol=$(ls "$work"/c/office-patrol-*.mcap)
"$bin/vigil" logs check "$patrol"
# Every exchange the agent had with the VLM is in the log: none lost on the way to the disk.
sent=$("$py" -c 'import json,sys; print(json.load(open(sys.argv[1]))["vlm"]["sent"])' "$work/c.status.json")
"$py" tests/interop/mcap_check.py patrol "$patrol" "$sent"
doctor "$patrol"

echo "mcap interop: a run whose agent is SIGKILLed while frames flow"
record "vigil/interop-mcap-b-$$" "$work/b" 0 background
sleep 6
kill -KILL "$agent_pid"
kill -TERM "$detector_pid" "$sensor_pid"
wait "$agent_pid" 2>/dev/null || true
wait "$sensor_pid" 2>/dev/null || true
crashed=$(ls "$work"/b/*.mcap)
if "$bin/vigil" logs check "$crashed" >/dev/null; then
  echo "mcap interop: FAIL: a killed agent's file checks as finished" >&2
  exit 1
fi
# Messages of the complete chunks, as our own reader counts them (the check exits non-zero).
expected=$( ("$bin/vigil" logs check --json "$crashed" 2>/dev/null || true) |
  "$py" -c 'import json,sys; print(json.load(sys.stdin)["messages"])')
"$py" tests/interop/mcap_check.py crashed "$crashed" "$expected"
# The doctor must see the crash too (an unfinished chunk, no DataEnd, no Footer).
status=0
out=$("$py" tests/interop/mcap_doctor.py "$crashed" 2>&1) || status=$?
printf '%s\n' "$out" | tail -4 | sed 's/^/  /'
if ((status != 1)); then
  echo "mcap interop: FAIL: mcap_doctor.py exits $status (not 1) on the killed agent's file" >&2
  exit 1
fi
"$bin/vigil" logs recover "$crashed" -o "$work/recovered.mcap"
"$py" tests/interop/mcap_check.py recovered "$work/recovered.mcap"
info "$work/recovered.mcap"
doctor "$work/recovered.mcap"
echo "mcap interop: OK"
