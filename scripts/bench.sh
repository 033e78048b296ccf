#!/usr/bin/env bash
# Latency benchmarks: multi-process IPC round trips, the criterion benches, and the whole
# loop in realtime mode; prints one combined table.
#
#   scripts/bench.sh [--quick] [--no-build] [--out DIR] [--no-criterion] [--only-criterion] [--only-loop] [--no-loop]
#                    [--ipc-args "ARGS"] [--criterion-args "ARGS"]
#
#  1. builds the release binaries (unless --no-build);
#  2. runs `ipc-bench` (full sweep ≈ 2 min; --quick ≈ 10 s), JSON in DIR/ipc.json;
#  3. runs `cargo bench --bench NAME` for every [[bench]] of the root Cargo.toml whose
#     source exists (missing ones are skipped and listed), each bounded by the criterion
#     arguments (default: --warm-up-time 1 --measurement-time 3; --quick: 0.3 / 1);
#  4. runs the UAV scenario in realtime mode through the supervisor, four cases (below),
#     for LOOP_SECS simulated seconds each (default 8; --quick: 2);
#  5. prints one table: the IPC rows, the criterion rows (median with its 95 % interval,
#     and p50/p90/p99/max over criterion's samples), and the whole-loop rows.
# DIR defaults to runs/bench (git-ignored). Exit status: 0 if every step that ran succeeded.
set -uo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
out="$here/runs/bench"
quick=0
build=1
do_ipc=1
do_loop=1
do_criterion=1
ipc_args=""
criterion_args=""
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) quick=1; shift ;;
    --no-build) build=0; shift ;;
    --out) out="$2"; shift 2 ;;
    --no-criterion) do_criterion=0; shift ;;
    --only-criterion) do_ipc=0; do_loop=0; shift ;;
    --only-loop) do_ipc=0; do_criterion=0; shift ;;
    --no-loop) do_loop=0; shift ;;
    --ipc-args) ipc_args="$2"; shift 2 ;;
    --criterion-args) criterion_args="$2"; shift 2 ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) echo "bench: unknown argument $1" >&2; exit 2 ;;
  esac
done
mkdir -p "$out"
out="$(cd "$out" && pwd)"
bin="${CARGO_TARGET_DIR:-$here/target}/release"
crit_dir="${CARGO_TARGET_DIR:-$here/target}/criterion"
export IOX2_LOG_LEVEL="${IOX2_LOG_LEVEL:-Error}"
command -v jq >/dev/null || { echo "bench: jq is required for the table" >&2; exit 2; }
if [ -z "$criterion_args" ]; then
  if [ "$quick" = 1 ]; then criterion_args="--warm-up-time 0.3 --measurement-time 1"
  else criterion_args="--warm-up-time 1 --measurement-time 3"; fi
fi
status=0
say() { echo "bench: $*" >&2; }

if [ "$build" = 1 ]; then
  say "building release binaries"
  (cd "$here" && cargo build --release --bin ipc-bench -q) || { say "build failed"; exit 2; }
fi

# ---- 1. IPC round trips ---------------------------------------------------------------
ipc_ok=0
if [ "$do_ipc" = 1 ]; then
  q=""; [ "$quick" = 1 ] && q="--quick"
  say "ipc-bench $q $ipc_args"
  # shellcheck disable=SC2086
  if "$bin/ipc-bench" $q $ipc_args --json "$out/ipc.json" >"$out/ipc.txt" 2>"$out/ipc.log"; then
    ipc_ok=1
  else
    say "ipc-bench failed (see $out/ipc.log)"; status=1
    [ -s "$out/ipc.json" ] && ipc_ok=1
  fi
fi

# ---- 2. criterion benches ---------------------------------------------------------------
# [[bench]] entries of the root Cargo.toml: "name<TAB>path" (path empty when not given).
benches="$(awk '
  /^\[\[bench\]\]/ { if (n != "") print n "\t" p; inb = 1; n = ""; p = ""; next }
  /^\[/ { if (inb && n != "") print n "\t" p; inb = 0; n = ""; p = ""; next }
  inb && /^name *=/ { s = $0; sub(/^name *= *"/, "", s); sub(/".*/, "", s); n = s }
  inb && /^path *=/ { s = $0; sub(/^path *= *"/, "", s); sub(/".*/, "", s); p = s }
  END { if (inb && n != "") print n "\t" p }
' "$here/Cargo.toml")"
ran=()
skipped=()
failed=()
marker="$out/.criterion-start"
if [ "$do_criterion" = 1 ]; then
  touch "$marker"
  sleep 1   # criterion's files must be strictly newer than the marker
  while IFS=$'\t' read -r name path; do
    [ -n "$name" ] || continue
    src="${path:-benches/$name.rs}"
    if [ ! -f "$here/$src" ]; then skipped+=("$name (no $src)"); continue; fi
    say "cargo bench --bench $name -- $criterion_args"
    # shellcheck disable=SC2086
    if (cd "$here" && cargo bench -q --bench "$name" -- $criterion_args) >"$out/bench-$name.txt" 2>&1; then
      ran+=("$name")
    else
      failed+=("$name"); status=1
      say "cargo bench --bench $name failed (see $out/bench-$name.txt)"
    fi
  done <<<"$benches"
fi

# ---- 3. whole loop ------------------------------------------------------------------------
# The UAV scenario in realtime mode (Ts = 10 ms, budget 6 ms) through the supervisor.
# The plant records the loop latency (state send stamp → input received) in
# trajectory.csv's `latency_us`, the controller its solve time in controller.csv's
# `solve_us`; overhead = latency − solve of the same step = the three hops.
# Cases: idle / a CPU hog pinned to CPU 1, each with the supervisor's realtime
# defaults (PM QoS held by the controller, plant SCHED_FIFO 30, controller SCHED_FIFO 20,
# lidar-sim nice 10) and without any of them ("plain": RT_SCHED=0, --no-pm-qos).
# The split rows: state hop (controller wake − state stamp, controller_summary.json),
# input hop (plant receive − input stamp, plant_summary.json) and the controller's
# residence outside the solve.
loop_json="$out/loop.json"
rm -f "$loop_json"
loop_secs="${LOOP_SECS:-8}"
[ "$quick" = 1 ] && loop_secs=2
if [ "$do_loop" = 1 ]; then
  ldir="$out/loop"
  mkdir -p "$ldir"
  sc="$ldir/uav_realtime.toml"
  sed -e "s/^duration_s = 130.0/duration_s = $loop_secs/" -e 's/^mode = "lockstep"/mode = "realtime"/' \
      -e 's/^budget_ms = 40.0/budget_ms = 6.0/' -e "s#^map = \"maps/#map = \"$here/scenarios/maps/#" \
      "$here/scenarios/uav_cluttered.toml" > "$sc"
  : > "$ldir/cases.txt"
  for case in plain hog+plain default hog+default; do
    hog_pid=""
    case "$case" in hog*) taskset -c 1 sh -c 'while :; do :; done' & hog_pid=$! ;; esac
    envs=()
    case "$case" in *plain) envs=(RT_SCHED=0 CONTROLLER_ARGS=--no-pm-qos) ;; esac
    env "${envs[@]}" "$here/scripts/supervise.sh" "$sc" --out "$ldir/$case" --no-build --quiet \
      --prefix "tmpc-bench/loop/$$/$case" >/dev/null 2>&1 || true
    [ -n "$hog_pid" ] && kill "$hog_pid" 2>/dev/null
    echo "$case $ldir/$case" >> "$ldir/cases.txt"
  done
  python3 - "$ldir/cases.txt" "$loop_json" <<'PY'
import csv, json, sys
rows = []
def pct(v, p):
    v = sorted(v)
    if not v: return None
    import math
    return v[min(len(v), max(1, math.ceil(p * len(v)))) - 1]
for line in open(sys.argv[1]):
    case, d = line.split()
    try:
        solve = {int(r["seq"]): float(r["solve_us"]) for r in csv.DictReader(open(f"{d}/controller.csv"))}
        lat, over = [], []
        for r in csv.DictReader(open(f"{d}/trajectory.csv")):
            if r["kind"] != "sample" or not r.get("latency_us") or not r.get("input_seq"):
                continue
            l = float(r["latency_us"]); lat.append(l)
            s = solve.get(int(r["input_seq"]))
            if s is not None: over.append(l - s)
        summ = json.load(open(f"{d}/summary.json"))
    except Exception as e:
        rows.append({"case": case, "error": str(e)}); continue
    ctl = json.load(open(f"{d}/controller_summary.json"))
    plant = json.load(open(f"{d}/plant_summary.json"))
    for name, v in (("loop latency", lat), ("overhead (latency − solve)", over)):
        rows.append({"case": f"{case}: {name}", "n": len(v), "p50_us": pct(v, .5), "p90_us": pct(v, .9),
                     "p99_us": pct(v, .99), "p999_us": pct(v, .999), "max_us": max(v) if v else None,
                     "deadline_misses": summ.get("deadline_misses"), "fallbacks": summ.get("fallbacks")})
    for name, p in (("  state hop", ctl.get("state_hop_us")), ("  residence outside the solve", ctl.get("residence_us")),
                    ("  input hop", plant.get("input_hop_us"))):
        if p:
            rows.append({"case": f"{case}: {name}", "n": p.get("n", len(lat)), "p50_us": p.get("p50"),
                         "p90_us": p.get("p90"), "p99_us": p.get("p99"), "p999_us": None, "max_us": p.get("max")})
json.dump({"rows": rows}, open(sys.argv[2], "w"), indent=1)
PY
fi

# ---- 4. one table ----------------------------------------------------------------------
{
  echo "==== latency benchmarks — $(date -u +%Y-%m-%dT%H:%M:%SZ) — $(sed -n 's/^model name\t*: //p' /proc/cpuinfo | head -1), $(nproc) cores, kernel $(uname -r)"
  echo
  echo "---- 1. IPC round trip between two processes (ipc-bench; µs) ----"
  if [ "$do_ipc" = 0 ]; then
    echo "(skipped)"
  elif [ "$ipc_ok" = 1 ]; then
    cat "$out/ipc.txt"
  else
    echo "(failed: $out/ipc.log)"
  fi
  echo
  echo "---- 2. in-process (criterion; per iteration) ----"
  if [ "$do_criterion" = 0 ]; then
    echo "(skipped)"
  else
    printf '%-44s %11s %23s %10s %10s %10s %10s %5s\n' \
      "benchmark" "median" "median 95% CI" "p50" "p90" "p99" "max" "n"
    found=0
    while IFS= read -r bj; do
      d="$(dirname "$bj")"
      [ -f "$d/estimates.json" ] && [ -f "$d/sample.json" ] || continue
      found=1
      jq -nr --slurpfile b "$bj" --slurpfile e "$d/estimates.json" --slurpfile s "$d/sample.json" '
        def fmt: if . >= 1e9 then "\(. / 1e9 * 1000 | round / 1000) s"
                 elif . >= 1e6 then "\(. / 1e6 * 100 | round / 100) ms"
                 elif . >= 1e3 then "\(. / 1e3 * 100 | round / 100) µs"
                 else "\(. * 10 | round / 10) ns" end;
        def pct(q): . as $a | ($a | length) as $n
                 | $a[([(((q * $n) | ceil) - 1), 0] | max)];
        ($s[0] as $x | [range(0; $x.iters | length) | $x.times[.] / $x.iters[.]] | sort) as $per
        | [ $b[0].full_id,
            ($e[0].median.point_estimate | fmt),
            "[\($e[0].median.confidence_interval.lower_bound | fmt), \($e[0].median.confidence_interval.upper_bound | fmt)]",
            ($per | pct(0.5) | fmt), ($per | pct(0.9) | fmt), ($per | pct(0.99) | fmt),
            ($per | last | fmt), ($per | length | tostring) ]
        | @tsv' | awk -F'\t' '{ printf "%-44s %11s %23s %10s %10s %10s %10s %5s\n", $1, $2, $3, $4, $5, $6, $7, $8 }'
    done < <(find "$crit_dir" -path '*/new/benchmark.json' -newer "$marker" 2>/dev/null | sort)
    [ "$found" = 1 ] || echo "(no criterion results)"
    echo "p50/p90/p99/max are over criterion's samples (each sample is the mean of a batch of iterations),"
    echo "so they understate single-call tails."
    # Benches may print their own per-call summaries as "[summary] ..." lines.
    for name in "${ran[@]}"; do
      grep -h '^\[summary\]' "$out/bench-$name.txt" 2>/dev/null | sed "s/^\[summary\]/[$name]/"
    done
    [ ${#ran[@]} -gt 0 ] && echo "ran: ${ran[*]}"
    [ ${#skipped[@]} -gt 0 ] && echo "skipped (source missing): ${skipped[*]}"
    [ ${#failed[@]} -gt 0 ] && echo "FAILED: ${failed[*]} (logs in $out)"
  fi
  echo
  echo "---- 3. whole loop in realtime mode (state send → input at plant; µs) ----"
  if [ -f "$loop_json" ]; then
    printf '%-44s %6s %9s %9s %9s %9s %9s\n' "case" "n" "p50" "p90" "p99" "p99.9" "max"
    jq -r 'def f: if . == null then "-" else (. * 10 | round / 10 | tostring) end;
           .rows[] | [.case, (.n // "-" | tostring), (.p50_us | f), (.p90_us | f), (.p99_us | f), (.p999_us | f), (.max_us | f)]
           | @tsv' "$loop_json" |
      awk -F'\t' '{ printf "%-44s %6s %9s %9s %9s %9s %9s\n", $1, $2, $3, $4, $5, $6, $7 }'
  else
    echo "(skipped)"
  fi
} | tee "$out/summary.txt"
say "results in $out (summary.txt, ipc.json, bench-*.txt)"
exit "$status"
