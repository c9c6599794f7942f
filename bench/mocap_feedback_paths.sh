#!/usr/bin/env bash
# Mocap feedback through the two mocap sources (docs/PERFORMANCE.md, "shoulderd's mocap feedback
# over QTM vs in process"): runs a fresh shoulderd on CONFIG with mocap feedback and reports each
# trajectory's recorded RMSE and, from its state.csv, the RMSE over its last period.
#   bench/mocap_feedback_paths.sh CONFIG TIME_SCALE CONTROLLER REPEATS [TRAJECTORY...]
#   e.g. bench/mocap_feedback_paths.sh config/sim-rig-qtm.yaml 20 paper 4
#        bench/mocap_feedback_paths.sh config/sim-rig.yaml 1 ff-pi 1 circle
# CONTROLLER: ff-pi | paper. TRAJECTORY: lemniscate star (default) or circle (10 s, 15 mm).
# Needs build/bin/shoulderd and build/bin/shoulderctl (scripts/test.sh builds them).
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 4 ] || { sed -n 2,9p "$0"; exit 2; }
cfg=$1 scale=$2 ctl=$3 repeats=$4
shift 4
if [ $# -ge 1 ]; then trajectories=("$@"); else trajectories=(lemniscate star); fi
runs=$(mktemp -d /tmp/mocap-paths.XXXX)
build/bin/shoulderd --config "$cfg" --listen 127.0.0.1:0 --runs-dir "$runs" --feedback mocap --time-scale "$scale" \
  >"$runs/shoulderd.out" 2>"$runs/shoulderd.err" &
pid=$!
trap 'kill $pid 2>/dev/null; wait $pid 2>/dev/null || true' EXIT
for _ in $(seq 300); do grep -q '^listening on' "$runs/shoulderd.out" && break; sleep 0.1; done
target=$(sed -n 's/^listening on //p' "$runs/shoulderd.out")
[ -n "$target" ] || { cat "$runs/shoulderd.err"; exit 1; }
ctlr=(build/bin/shoulderctl --target "$target")
[ "$ctl" = paper ] && "${ctlr[@]}" config set --controller paper >/dev/null
for t in "${trajectories[@]}"; do
  case $t in
    lemniscate) period=25; args=() ;;
    star) period=40; args=() ;;
    circle) period=10; args=(--period-s 10 --radius-mm 15) ;;
    *) echo "unknown trajectory $t" >&2; exit 2 ;;
  esac
  line=$("${ctlr[@]}" run "$t" "${args[@]}" --wait --repeats "$repeats" 2>&1 | tail -1 || true)
  run=$(grep -o '[0-9]\{8\}T[0-9]\{6\}Z-[0-9]*' <<<"$line" | head -1)
  last=$(/usr/bin/python3 - "$runs/$run/state.csv" "$period" <<'PY'
import csv, math, sys
rows = [r for r in csv.DictReader(open(sys.argv[1])) if r["state"] == "running" and r["mocap_valid"] == "1"]
end = float(rows[-1]["t_s"])
last = [r for r in rows if float(r["t_s"]) > end - float(sys.argv[2])]
se = sum((float(r[f"ref_{a}_mm"]) - float(r[f"mocap_{a}_mm"])) ** 2 for r in last for a in "xyz")
print(f"{math.sqrt(se / len(last)):.3f}")
PY
)
  echo "$cfg x$scale $ctl $t (repeats $repeats): $line | last period RMSE $last mm"
  "${ctlr[@]}" reset --reason "bench: next run" >/dev/null 2>&1 || true
done
"${ctlr[@]}" info | grep '^mocap:'
# The loop's tick count, to set the mocap line's frames and lock-step waits against.
"${ctlr[@]}" --json status | /usr/bin/python3 -c 'import json, sys; s = json.load(sys.stdin); print("loop: %d ticks, %.1f s of rig time" % (int(s["sequence"]) + 1, s["t_s"]))'
