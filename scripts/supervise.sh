#!/usr/bin/env bash
# Supervisor: runs one scenario as three processes over iceoryx2.
#
#   scripts/supervise.sh [SCENARIO] [--out DIR] [--prefix P] [--no-build] [--quiet]
#
# With no SCENARIO it runs scenarios/uav_cluttered.toml. It builds the release
# binaries if needed, validates the scenario with --check, starts the
# controller, lidar-sim (only with a [sensor]) and the plant (plant-sim, or the
# scenario's plant.command), waits until each is ready, shows a progress line,
# forwards SIGINT/SIGTERM, stops the others when the plant finishes, reports
# any process that failed by name, and writes summary.json and the pictures.
# Exit status: 0 if every process exited 0 and the summary is ok.
set -uo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
scenario=""
out=""
prefix=""
build=1
quiet=0
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --prefix) prefix="$2"; shift 2 ;;
    --no-build) build=0; shift ;;
    --quiet) quiet=1; shift ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    -*) echo "supervise: unknown option $1" >&2; exit 2 ;;
    *) scenario="$1"; shift ;;
  esac
done
[ -n "$scenario" ] || scenario="$here/scenarios/uav_cluttered.toml"
[ -f "$scenario" ] || { echo "supervise: scenario not found: $scenario" >&2; exit 2; }
scenario="$(cd "$(dirname "$scenario")" && pwd)/$(basename "$scenario")"
name="$(basename "$scenario" .toml)"
[ -n "$out" ] || out="$here/runs/$name"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
[ -n "$prefix" ] || prefix="tmpc/${name}/$$"
bin="${CARGO_TARGET_DIR:-$here/target}/release"
export IOX2_LOG_LEVEL="${IOX2_LOG_LEVEL:-Error}"
export RUST_LOG="${RUST_LOG:-info}"

say() { [ "$quiet" = 1 ] || echo "supervise: $*" >&2; }

if [ "$build" = 1 ]; then
  say "building release binaries"
  (cd "$here" && cargo build --release --workspace --bins -q) || { echo "supervise: build failed" >&2; exit 2; }
fi
for b in controller plant-sim lidar-sim tmpc-report; do
  [ -x "$bin/$b" ] || { echo "supervise: missing binary $bin/$b (run without --no-build)" >&2; exit 2; }
done

# Validate before anything starts.
if ! "$bin/controller" --scenario "$scenario" --check >"$out/check.txt" 2>&1; then
  echo "supervise: scenario rejected:" >&2; cat "$out/check.txt" >&2; exit 2
fi
say "$(head -n 1 "$out/check.txt")"

has_sensor=0
grep -qE '^\[sensor\]' "$scenario" && has_sensor=1
plant_cmd=()
# plant.command = ["prog", "arg", ...] (a custom plant process, e.g. in Python).
cmd_line="$(sed -n '/^\[plant\]/,/^\[/{/^command *=/p}' "$scenario")"
if [ -n "$cmd_line" ]; then
  readarray -t plant_cmd < <(python3 -c 'import sys,tomllib; d=tomllib.load(open(sys.argv[1],"rb")); print("\n".join(d["plant"]["command"]))' "$scenario")
  say "custom plant: ${plant_cmd[*]}"
fi

rm -f "$out"/.ready-* "$out"/summary.json "$out"/progress.txt
# Remove leftovers of dead iceoryx2 nodes from earlier crashed runs.
"$bin/controller" cleanup >>"$out/supervisor.log" 2>&1 || true

declare -A pid=()
declare -A code=()
declare -A restarts=()
failures=()
restart_policy="$(sed -n '/^\[run\]/,/^\[/{s/^restart *= *"\(.*\)".*/\1/p}' "$scenario")"
max_restarts="$(sed -n '/^\[run\]/,/^\[/{s/^max_restarts *= *\([0-9]*\).*/\1/p}' "$scenario")"
[ -n "$restart_policy" ] || restart_policy=never
[ -n "$max_restarts" ] || max_restarts=3

common_args=(--scenario "$scenario" --prefix "$prefix" --out "$out")

# Real-time scheduling in realtime mode (its effect on the loop overhead:
# docs/measurements.md, "Whole loop"): the plant runs SCHED_FIFO 30 and the controller
# SCHED_FIFO 20 (above everything else, the plant first: its tick and its input wake-up
# are the loop's edges), lidar-sim at nice 10 (its ray casts must not delay either). Each
# falls back to the default scheduler with a warning where not permitted.
# RT_SCHED=0 disables it; CONTROLLER_ARGS replaces the controller's flags.
mode="$(sed -n 's/^run: mode=\([a-z]*\).*/\1/p' "$out/check.txt")"
plant_wrap=()
lidar_wrap=()
controller_args="${CONTROLLER_ARGS-}"
if [ "$mode" = realtime ] && [ "${RT_SCHED:-1}" != 0 ]; then
  if chrt -f 30 true 2>/dev/null; then
    plant_wrap=(chrt -f 30)
  else
    say "warning: SCHED_FIFO not permitted; the plant runs with the default scheduler"
  fi
  lidar_wrap=(nice -n 10)
  [ -n "${CONTROLLER_ARGS+x}" ] || controller_args="--fifo 20"
fi
start() {
  local p="$1"
  case "$p" in
    # CONTROLLER_ARGS: extra flags, e.g. the real-time settings "--cpu 0 --fifo 20 --mlockall".
    # shellcheck disable=SC2086
    controller) "$bin/controller" "${common_args[@]}" $controller_args 2>>"$out/controller.log" & ;;
    lidar-sim) "${lidar_wrap[@]}" "$bin/lidar-sim" "${common_args[@]}" 2>>"$out/lidar-sim.log" & ;;
    plant)
      if [ ${#plant_cmd[@]} -gt 0 ]; then
        (cd "$(dirname "$scenario")" && exec "${plant_wrap[@]}" "${plant_cmd[@]}" "${common_args[@]}") 2>>"$out/plant.log" &
      else
        "${plant_wrap[@]}" "$bin/plant-sim" "${common_args[@]}" 2>>"$out/plant.log" &
      fi ;;
  esac
  pid[$p]=$!
  say "started $p (pid ${pid[$p]})"
}

stop_all() {
  local sig="${1:-TERM}"
  for p in "${!pid[@]}"; do
    [ -n "${pid[$p]}" ] && kill -"$sig" "${pid[$p]}" 2>/dev/null
  done
}

interrupted=0
on_signal() { interrupted=1; say "signal received, stopping"; stop_all TERM; }
trap on_signal INT TERM

wait_ready() {
  local p="$1" t=0
  while [ ! -e "$out/.ready-$p" ]; do
    if ! kill -0 "${pid[$p]}" 2>/dev/null; then return 1; fi
    sleep 0.05; t=$((t + 1))
    [ $t -gt 600 ] && { echo "supervise: $p not ready after 30 s" >&2; return 1; }
  done
  return 0
}

procs=(controller)
[ "$has_sensor" = 1 ] && procs+=(lidar-sim)
procs+=(plant)
failed_start=0
for p in "${procs[@]}"; do
  start "$p"
  if [ "$p" != plant ] && ! wait_ready "$p"; then
    echo "supervise: $p failed to start, see $out/$p.log" >&2
    failed_start=1
    break
  fi
done

# Supervision loop: progress line; restart policy; stop when the plant is done.
reap() {
  local p="$1"
  wait "${pid[$p]}" 2>/dev/null
  code[$p]=$?
  pid[$p]=""
}
last_progress=""
while [ "$failed_start" = 0 ]; do
  for p in "${procs[@]}"; do
    if [ -n "${pid[$p]:-}" ] && ! kill -0 "${pid[$p]}" 2>/dev/null; then
      reap "$p"
      if [ "$p" = plant ] && [ "${code[$p]}" = 0 ]; then
        continue
      fi
      if [ "$interrupted" = 0 ] && [ "${code[$p]}" != 0 ]; then
        echo "" >&2
        echo "supervise: process $p died (exit ${code[$p]})" >&2
        n="${restarts[$p]:-0}"
        if [ "$restart_policy" = on_failure ] && [ "$n" -lt "$max_restarts" ]; then
          failures+=(--process "$p#$((n + 1))=${code[$p]}")
          restarts[$p]=$((n + 1))
          say "restarting $p (restart $((n + 1)) of $max_restarts)"
          # Keep the records of the failed instance next to the new ones.
          if [ "$p" = plant ]; then
            for f in trajectory.csv plant_summary.json; do
              [ -f "$out/$f" ] && mv "$out/$f" "$out/${f%.*}.failed$((n + 1)).${f##*.}"
            done
          fi
          "$bin/controller" cleanup >>"$out/supervisor.log" 2>&1 || true
          start "$p"
        fi
      fi
    fi
  done
  [ -z "${pid[plant]:-}" ] && break
  if [ "$quiet" = 0 ] && [ -f "$out/progress.txt" ]; then
    line="$(cat "$out/progress.txt" 2>/dev/null)"
    if [ -n "$line" ] && [ "$line" != "$last_progress" ]; then
      printf '\r%-110s' "$line" >&2
      last_progress="$line"
    fi
  fi
  sleep 0.2
done
[ "$quiet" = 0 ] && echo "" >&2

# The plant is done (or something failed): let the others finish on the FINAL state, then stop them.
for _ in $(seq 1 50); do
  alive=0
  for p in "${procs[@]}"; do [ -n "${pid[$p]:-}" ] && kill -0 "${pid[$p]}" 2>/dev/null && alive=1; done
  [ $alive = 0 ] && break
  sleep 0.1
done
stop_all TERM
sleep 0.5
stop_all KILL
for p in "${procs[@]}"; do
  if [ -n "${pid[$p]:-}" ]; then reap "$p"; fi
  [ -n "${code[$p]:-}" ] || code[$p]=255
done
"$bin/controller" cleanup >>"$out/supervisor.log" 2>&1 || true
rm -f "$out"/.ready-*

status=0
report_args=("${failures[@]}")
for p in "${procs[@]}"; do
  report_args+=(--process "$p=${code[$p]}")
  if [ "${code[$p]}" != 0 ]; then
    echo "supervise: FAILED: $p exited with ${code[$p]} (log: $out/$p.log)" >&2
    status=1
  fi
done
if [ ${#failures[@]} -gt 0 ]; then
  echo "supervise: FAILED: restarted after a failure: ${failures[*]}" >&2
  status=1
fi
[ "$interrupted" = 1 ] && status=130
"$bin/tmpc-report" --scenario "$scenario" --out "$out" "${report_args[@]}" >"$out/report.txt" 2>&1
rc=$?
if [ $rc -ne 0 ] && [ $status = 0 ]; then status=1; fi
say "summary: $out/summary.json"
[ "$quiet" = 1 ] || sed -n '1,200p' "$out/summary.json" 2>/dev/null | python3 -c '
import json,sys
try:
    d=json.load(sys.stdin)
except Exception:
    sys.exit(0)
keys=["steps","sim_time_s","final_error_norm","arrival_time_s","collisions","min_clearance_m","deadline_misses","fallbacks","safe_stops","solve_us","loop_latency_us","ok","reasons"]
for k in keys: print(f"  {k}: {d.get(k)}", file=sys.stderr)
'
exit $status
