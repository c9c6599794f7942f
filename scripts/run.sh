#!/usr/bin/env bash
# Builds and starts the main job on the simulated rig: shoulderd, serving hasel.shoulder.v1 on
# 127.0.0.1:50051 (override with --listen HOST:PORT; any shoulderd flag passes through). It
# calibrates the simulated rig in virtual time (a few seconds), prints how to connect and
# `listening on HOST:PORT`, and serves until Ctrl-C (which ramps the rig down and exits 0).
# The paper's whole experiment is `build/bin/shoulder-sim paper --out runs` (docs/EXPERIMENTS.md).
#
# scripts/run.sh --demo: starts shoulderd at time scale 20 on a free port, runs
# clients/python/examples/paper_experiment.py against it (calibrate, then the lemniscate and the
# star on mocap and on self-sensing), prints the table, writes the figures under runs/demo/, and
# stops the service cleanly (SIGTERM: ramp down, exit 0).
#
# scripts/run.sh --web [--web-listen HOST:PORT] [shoulderd flags]: starts shoulderd as above and the
# operator console, shoulder-web, on http://127.0.0.1:8080 (docs/WEB.md), and prints the URL to
# open. Ctrl-C stops both (shoulderd ramps the rig down).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
cmake -S . -B build -G Ninja -DPython3_EXECUTABLE=/usr/bin/python3 >/dev/null
cmake --build build -j "$(nproc)" --target shoulderd hasel_proto_python

web_pid=""
# Starts shoulderd in the background (stderr to $1, the rest its flags) and waits for its
# "listening on HOST:PORT" line: sets sd_pid and target. Leaving the script stops it (and the
# console, once web_pid is set).
start_shoulderd() {
  local log=$1
  shift
  coproc SHOULDERD { exec build/bin/shoulderd "$@" 2>"$log"; }
  sd_pid=$SHOULDERD_PID
  trap 'kill -TERM $web_pid $sd_pid 2>/dev/null || true; wait 2>/dev/null || true' EXIT
  target=""
  while read -r line <&"${SHOULDERD[0]}"; do
    [[ "$line" == "listening on "* ]] && target="${line#listening on }" && break
  done
  [[ -n "$target" ]] || { echo "shoulderd did not start; see $log" >&2; exit 1; }
}

if [[ "${1:-}" == "--demo" ]]; then
  shift
  mkdir -p runs/demo
  start_shoulderd runs/demo/shoulderd.log --listen 127.0.0.1:0 --time-scale 20 --runs-dir runs/demo "$@"
  pid=$sd_pid
  echo "demo: shoulderd (simulated rig, time scale 20) on $target"
  status=0
  PYTHONPATH="$PWD/clients/python:$PWD/build/python" /usr/bin/python3 clients/python/examples/paper_experiment.py \
    --target "$target" --out runs/demo || status=$?
  kill -TERM "$pid"
  wait "$pid" && echo "demo: shoulderd stopped cleanly (exit 0)" || { echo "demo: shoulderd exited $?" >&2; status=1; }
  trap - EXIT
  exit $status
fi

if [[ "${1:-}" == "--web" ]]; then
  shift
  web_listen="127.0.0.1:8080"
  rest=()
  while [[ $# -gt 0 ]]; do
    case "$1" in
      --web-listen) web_listen="${2:?--web-listen needs HOST:PORT}"; shift 2 ;;
      --web-listen=*) web_listen="${1#--web-listen=}"; shift ;;
      *) rest+=("$1"); shift ;;
    esac
  done
  cmake --build build -j "$(nproc)" --target shoulder-web
  mkdir -p runs
  has_runs=0 has_listen=0
  for a in "${rest[@]}"; do [[ "$a" == --runs-dir* ]] && has_runs=1; [[ "$a" == --listen* ]] && has_listen=1; done
  extra=()
  [[ $has_runs == 0 ]] && extra+=(--runs-dir runs)
  [[ $has_listen == 0 ]] && extra+=(--listen 127.0.0.1:50051)
  start_shoulderd runs/shoulderd.log "${extra[@]}" "${rest[@]}"
  build/bin/shoulder-web --target "$target" --listen "$web_listen" >runs/shoulder-web.out 2>runs/shoulder-web.log &
  web_pid=$!
  url=""
  for _ in $(seq 100); do  # it prints the line once it listens, or exits with the reason
    line=$(grep -m1 '^serving on ' runs/shoulder-web.out 2>/dev/null || true)
    [[ -n "$line" ]] && url="${line#serving on }" && url="${url%% *}" && break
    kill -0 "$web_pid" 2>/dev/null || break
    sleep 0.1
  done
  [[ -n "$url" ]] || { echo "shoulder-web did not start: $(cat runs/shoulder-web.log)" >&2; exit 1; }
  cat <<MSG
shoulderd (simulated rig) on $target; its log: runs/shoulderd.log

  The operator console: $url

$(if [[ " ${rest[*]} " == *" --tokens"* ]]; then echo "Open it, enter a token from the tokens file and Connect."; else
  echo "Open it, leave the token empty (this shoulderd has no tokens: loopback clients are operators) and Connect."; fi)
Ctrl-C stops both.
MSG
  wait -n "$sd_pid" "$web_pid" || true
  exit 0
fi

listen="127.0.0.1:50051"
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
  [[ "${args[$i]}" == "--listen" && $((i + 1)) -lt ${#args[@]} ]] && listen="${args[$((i + 1))]}"
  [[ "${args[$i]}" == --listen=* ]] && listen="${args[$i]#--listen=}"
done
has_listen=0 has_runs=0
for a in "$@"; do
  [[ "$a" == --listen* ]] && has_listen=1
  [[ "$a" == --runs-dir* ]] && has_runs=1
done
extra=()
[[ $has_listen == 0 ]] && extra+=(--listen "$listen")
[[ $has_runs == 0 ]] && extra+=(--runs-dir runs)

cat <<MSG
shoulderd on the simulated rig. Connect from Python (Debian's /usr/bin/python3):

  PYTHONPATH=$PWD/build/python /usr/bin/python3
  >>> import grpc
  >>> from hasel.shoulder.v1 import shoulder_pb2 as pb, shoulder_pb2_grpc as rpc
  >>> rig = rpc.ShoulderStub(grpc.insecure_channel("$listen"))
  >>> rig.GetInfo(pb.GetInfoRequest())
  >>> next(iter(rig.StreamState(pb.StreamStateRequest(rate_Hz=10))))

The API, roles, TLS and examples: docs/SERVICE.md. Recordings and the safety log go to runs/.
MSG
exec build/bin/shoulderd "${extra[@]}" "$@"
