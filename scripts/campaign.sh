#!/usr/bin/env bash
# Monte Carlo campaigns: seeded missions, run on a local worker pool or by index.
#
#   scripts/campaign.sh generate --out DIR [--base FILE] [--n 50] [--seed 1] [--wind-max N] ...
#   scripts/campaign.sh run DIR [--jobs 2]      every case, then merge
#   scripts/campaign.sh run DIR --index I       one case (GNU parallel, Slurm, Kubernetes)
#   scripts/campaign.sh merge DIR               campaign.json, campaign.csv, histograms
#   add --no-build to skip the release build
#
# The script builds the release binaries if needed and execs tmpc-campaign (crate
# campaign/), which runs each case through tmpc-supervise. See docs/campaigns.md.
set -uo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
build=1
args=()
for a in "$@"; do
  case "$a" in
    --no-build) build=0 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) args+=("$a") ;;
  esac
done
bin="${CARGO_TARGET_DIR:-$here/target}/release"
if [ "$build" = 1 ]; then
  (cd "$here" && cargo build --release --workspace --bins -q) || { echo "campaign: build failed" >&2; exit 2; }
fi
[ -x "$bin/tmpc-campaign" ] || { echo "campaign: missing binary $bin/tmpc-campaign (run without --no-build)" >&2; exit 2; }
exec "$bin/tmpc-campaign" --root "$here" "${args[@]}"
