#!/usr/bin/env bash
# Lockstep runs are deterministic: this checks that two builds fly the same.
#
#   scripts/compare_runs.sh [--scenarios "S1 S2 …"] [--work DIR] REV_A REV_B
#   scripts/compare_runs.sh --dirs RUN_A RUN_B        compare two finished run folders
#
# For each revision it checks the tree out (git worktree, detached), builds the
# release binaries, and runs every scenario through that revision's own
# scripts/supervise.sh. Then it compares trajectory.csv and controller.csv of
# each scenario column by column: every column must be byte-identical except the
# timing columns (solve_us, latency_us, planner_us, and any column named *_wall_us or
# *_wall_ns). Exit 0 if all match, 1 if any differs, 2 on a usage or
# build error. The default scenarios are the three reference runs. The checkouts
# are removed when it ends; binaries and run folders stay under --work.
set -uo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
scenarios="scenarios/ball_plate_t1.toml scenarios/ball_plate_t2.toml scenarios/uav_cluttered.toml"
work="${TMPDIR:-/tmp}/tmpc-compare"
dirs=()
revs=()
while [ $# -gt 0 ]; do
  case "$1" in
    --scenarios) scenarios="$2"; shift 2 ;;
    --work) work="$2"; shift 2 ;;
    --dirs) dirs=("$2" "$3"); shift 3 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    -*) echo "compare_runs: unknown option $1" >&2; exit 2 ;;
    *) revs+=("$1"); shift ;;
  esac
done

# compare_csv A B: same rows, same columns, same bytes outside the timing columns.
compare_csv() {
  python3 - "$1" "$2" <<'PY'
import csv, sys
TIMING = {"solve_us", "latency_us", "planner_us"}
def timing(name):
    return name in TIMING or name.endswith("_wall_us") or name.endswith("_wall_ns")
def load(p):
    with open(p, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        sys.exit(f"{p}: empty")
    return rows[0], rows[1:]
ha, ra = load(sys.argv[1])
hb, rb = load(sys.argv[2])
if ha != hb:
    sys.exit(f"header differs:\n  {ha}\n  {hb}")
keep = [i for i, h in enumerate(ha) if not timing(h)]
if len(ra) != len(rb):
    print(f"row count differs: {len(ra)} vs {len(rb)}")
for n, (x, y) in enumerate(zip(ra, rb), start=2):
    for i in keep:
        if i >= len(x) or i >= len(y) or x[i] != y[i]:
            a = x[i] if i < len(x) else "<missing>"
            b = y[i] if i < len(y) else "<missing>"
            sys.exit(f"first difference at line {n}, column {ha[i]}: {a} vs {b}")
if len(ra) != len(rb):
    sys.exit(1)
print(f"identical: {len(ra)} rows, {len(keep)} of {len(ha)} columns compared")
PY
}

compare_dirs() {
  local ok=0 f
  for f in trajectory.csv controller.csv; do
    if [ ! -f "$1/$f" ] || [ ! -f "$2/$f" ]; then
      echo "  $f: missing in $1 or $2"; ok=1; continue
    fi
    printf '  %s: ' "$f"
    compare_csv "$1/$f" "$2/$f" || ok=1
  done
  return $ok
}

if [ ${#dirs[@]} -eq 2 ]; then
  compare_dirs "${dirs[0]}" "${dirs[1]}"; exit $?
fi
[ ${#revs[@]} -eq 2 ] || { echo "compare_runs: give two revisions (or --dirs A B); see --help" >&2; exit 2; }

mkdir -p "$work"
# The checkouts are removed on exit; the binaries and the run folders stay under $work.
cleanup() {
  local t
  for t in "$work"/*/src; do
    [ -d "$t" ] && git -C "$here" worktree remove --force "$t" >/dev/null 2>&1
  done
  git -C "$here" worktree prune >/dev/null 2>&1
}
trap cleanup EXIT
# run_rev REV: check out, build and run every scenario into $work/<sha>/<scenario>.
run_rev() {
  local rev="$1" sha tree target s name
  sha="$(git -C "$here" rev-parse --verify "$rev^{commit}")" || { echo "compare_runs: unknown revision $rev" >&2; return 2; }
  tree="$work/$sha/src"
  target="${CARGO_TARGET_DIR:-$work/target}"
  rm -rf "$tree"
  git -C "$here" worktree prune >/dev/null 2>&1
  git -C "$here" worktree add --detach "$tree" "$sha" >/dev/null 2>&1 || { echo "compare_runs: checkout of $rev failed" >&2; return 2; }
  echo "== $rev ($sha): build" >&2
  (cd "$tree" && CARGO_TARGET_DIR="$target" cargo build --release --workspace --bins -q) || { echo "compare_runs: build of $rev failed" >&2; return 2; }
  # Keep this revision's binaries: the shared target dir is rebuilt for the other one.
  mkdir -p "$work/$sha/bin/release"
  cp "$target"/release/{controller,plant-sim,lidar-sim,tmpc-report} "$work/$sha/bin/release/"
  for s in $scenarios; do
    name="$(basename "$s" .toml)"
    echo "== $rev: $name" >&2
    CARGO_TARGET_DIR="$work/$sha/bin" "$tree/scripts/supervise.sh" "$tree/$s" \
      --out "$work/$sha/$name" --prefix "tmpc-compare/$sha/$name/$$" --no-build --quiet \
      || echo "compare_runs: $rev $name: supervise exited non-zero (compared anyway)" >&2
  done
  echo "$sha"
}

sha_a="$(run_rev "${revs[0]}" | tail -n 1)" || exit 2
sha_b="$(run_rev "${revs[1]}" | tail -n 1)" || exit 2
[ -n "$sha_a" ] && [ -n "$sha_b" ] || exit 2
status=0
for s in $scenarios; do
  name="$(basename "$s" .toml)"
  echo "$name:"
  compare_dirs "$work/$sha_a/$name" "$work/$sha_b/$name" || status=1
done
[ $status = 0 ] && echo "all identical" || echo "DIFFERENT"
exit $status
