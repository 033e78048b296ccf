#!/usr/bin/env bash
# Supervisor: runs one scenario as three processes over iceoryx2.
#
#   scripts/supervise.sh [SCENARIO] [--out DIR] [--prefix P] [--no-build] [--quiet]
#
# With no SCENARIO it runs scenarios/uav_cluttered.toml. This script builds the
# release binaries if needed and execs the supervisor binary, tmpc-supervise
# (crate supervisor/), which validates the scenario (controller --check --json),
# refuses an unusable --out, starts the controller, lidar-sim (only with a [sensor])
# and the plant (plant-sim, or the scenario's plant.command), waits until each is
# ready, shows a progress line, applies run.restart (keeping a failed instance's
# records as NAME.failedN.EXT), forwards SIGINT/SIGTERM, stops the others when the
# plant finishes, reports every process by name (never_started included), and writes
# summary.json and the pictures. Its children die with it, even on SIGKILL; a closed
# stderr does not stop it (its messages also go to OUT/supervisor.log).
# Environment: RT_SCHED=0 (no real-time scheduling in realtime mode), CONTROLLER_ARGS
# (replaces the controller's extra flags), CARGO_TARGET_DIR, IOX2_LOG_LEVEL (Error),
# RUST_LOG (info), TMPC_REPORT_TIMEOUT_S (120).
# Exit status: 0 if every process exited 0 and the summary is ok, 1 if not, 2 on bad
# usage or scenario, 130 when stopped by SIGINT/SIGTERM.
set -uo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
build=1
quiet=0
for a in "$@"; do
  case "$a" in
    --no-build) build=0 ;;
    --quiet) quiet=1 ;;
    -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
  esac
done
bin="${CARGO_TARGET_DIR:-$here/target}/release"

if [ "$build" = 1 ]; then
  [ "$quiet" = 1 ] || echo "supervise: building release binaries" >&2 || true
  (cd "$here" && cargo build --release --workspace --bins -q) || { echo "supervise: build failed" >&2; exit 2; }
fi
[ -x "$bin/tmpc-supervise" ] || { echo "supervise: missing binary $bin/tmpc-supervise (run without --no-build)" >&2; exit 2; }
exec "$bin/tmpc-supervise" --root "$here" "$@"
