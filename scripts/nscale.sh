#!/usr/bin/env bash
# N-scaling of the controller step by instructions, the stable counterpart of the
# criterion benches' wall times: one cycle of the bench's windows
# (`controller/examples/bench_window`) under callgrind, counted inside
# `Controller::step` only, at N = 50 and N = 150 (--short, --long), and the ratio.
#
#   scripts/nscale.sh [--no-build] [--case contact|contact_1qp|moving|free] [--short N] [--long N]
#
# Cases (all: the UAV take-off, 60 recorded steps, a cold start at each cycle's first step):
#   contact      2 spheres fixed 2 m ahead of the start, the scenario's 3 SQP iterations
#                (criterion: uav_contact_N50 / _N150; both horizons' plans touch them)
#   contact_1qp  the same, one QP per step (uav_contact_1qp_N*)
#   moving       2 spheres placed anew 3 m ahead of every step, one QP per step
#                (uav_obs2_1qp_N*; only the N = 150 plans touch them)
#   free         no obstacles, one QP per step (uav_obs0_1qp_N*)
# A cycle's count is a run with --reps 2 minus one with --reps 1 (the recording pass and
# the start-up count in both). Needs valgrind; a case takes several minutes under it.
# Prints one line per horizon and the ratio; exit status 0 on success.
set -euo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
build=1
case_name=contact
n_lo=50
n_hi=150
while [ $# -gt 0 ]; do
  case "$1" in
    --no-build) build=0; shift ;;
    --case) case_name="$2"; shift 2 ;;
    --short) n_lo="$2"; shift 2 ;;
    --long) n_hi="$2"; shift 2 ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    *) echo "nscale: unknown argument $1" >&2; exit 2 ;;
  esac
done
case "$case_name" in
  contact) flags=(--spheres static --ahead 2 --sqp-iters 3) ;;
  contact_1qp) flags=(--spheres static --ahead 2 --sqp-iters 1) ;;
  moving) flags=(--spheres moving --sqp-iters 1) ;;
  free) flags=(--obstacles 0 --sqp-iters 1) ;;
  *) echo "nscale: --case $case_name: expected contact, contact_1qp, moving or free" >&2; exit 2 ;;
esac
command -v valgrind > /dev/null || { echo "nscale: valgrind is not installed" >&2; exit 2; }
if [ "$build" = 1 ]; then
  cargo build --release -q -p controller --example bench_window --manifest-path "$here/Cargo.toml"
fi
bin="$here/target/release/examples/bench_window"
[ -x "$bin" ] || { echo "nscale: $bin missing (build it, or drop --no-build)" >&2; exit 2; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# instructions inside Controller::step for horizon $1 and $2 cycles
count() {
  local out="$tmp/cg.$1.$2"
  valgrind --tool=callgrind \
    --toggle-collect='*Controller::step*' --callgrind-out-file="$out" "$bin" \
    "${flags[@]}" --horizon "$1" --reps "$2" > "$tmp/log.$1.$2" 2>&1 || { echo "nscale: valgrind failed, see below" >&2; cat "$tmp/log.$1.$2" >&2; exit 1; }
  awk '/^summary:/ { print $2; exit }' "$out"
}

declare -A cyc
for n in "$n_lo" "$n_hi"; do
  one="$(count "$n" 1)"
  two="$(count "$n" 2)"
  cyc[$n]=$((two - one))
  report="$(grep -v '^==' "$tmp/log.$n.2" | head -1 | cut -d';' -f1)"
  awk -v c="$case_name" -v n="$n" -v i="${cyc[$n]}" -v r="$report" \
    'BEGIN { printf "case %s, N = %s: %.1f M instructions per 60-step cycle (%s)\n", c, n, i / 1e6, r }'
done
awk -v a="${cyc[$n_hi]}" -v b="${cyc[$n_lo]}" -v h="$n_hi" -v l="$n_lo" \
  'BEGIN { printf "N = %s / N = %s: %.2f×\n", h, l, a / b }'
