#!/usr/bin/env bash
# Interop check of the run logs (MCAP), called by tests/interop/run:
#   1. a recorded run (sensor world:office:change1 + simulated detector + agent with queries,
#      baseline run started and stopped with the `vigil` CLI) decodes on every channel with
#      the Python reference readers (tests/interop/mcap_check.py finished);
#   2. tests/interop/mcap_doctor.py (a Python port of `mcap doctor` with the spec's structural
#      rules) reports no error on it, and so does `mcap doctor` (mcap-cli) when installed;
#   3. a second run whose agent is SIGKILLed: NonSeekingReader reads exactly the messages of
#      the closed chunks (as counted by `vigil logs check --json`), mcap_doctor.py reports
#      errors on it, `vigil logs recover`
#      rewrites it, and the recovered file reads whole with a seeking reader and passes
#      mcap_doctor.py (and `mcap doctor` when installed).
# Usage: mcap_interop.sh PYTHON BIN_DIR
set -euo pipefail
py=$1
bin=$2
mcap_tool=${VIGIL_MCAP_CLI:-$(command -v mcap || true)}
work=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  rm -rf "$work"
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

# record PREFIX DIR FRAMES [background]: agent + detector + sensor with a started run; leaves the
# agent running (and the sensor too with `background`).
record() {
  local prefix=$1 dir=$2 frames=$3 port
  port=$(free_port)
  url="http://127.0.0.1:$port"
  # INFO: the run log records the agent's log lines (foxglove.Log) after this filter.
  RUST_LOG=info "$bin/vigil-agent" --prefix "$prefix" --record-dir "$dir" --status-interval 0 \
    --api-bind "127.0.0.1:$port" >/dev/null 2>"$dir.agent.log" &
  agent_pid=$!
  pids+=("$agent_pid")
  wait_agent "$url"
  RUST_LOG=warn "$bin/vigil-sim-detector" --prefix "$prefix" >/dev/null &
  detector_pid=$!
  pids+=("$detector_pid")
  "$bin/vigil" --url "$url" queries "small items" electronics "general clutter" >/dev/null
  "$bin/vigil" --url "$url" run start --baseline --site office >/dev/null
  RUST_LOG=warn "$bin/vigil-sensor" --prefix "$prefix" --source world:office:change1 --frames "$frames" \
    --fps 30 --width 320 --height 240 --wait-for-subscriber 10 >/dev/null &
  sensor_pid=$!
  pids+=("$sensor_pid")
  if [[ "${4:-}" != background ]]; then
    wait "$sensor_pid"
    sleep 2
  fi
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
