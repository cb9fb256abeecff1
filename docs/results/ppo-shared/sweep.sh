#!/usr/bin/env bash
# The shared protocol's update settings on held-out seeds (10–17 unless SEEDS says otherwise;
# docs/results/fig6-1500 runs seeds 0–9): one line per setting, each a JSON of `PpoConfig`
# fields over `PpoConfig::shared`'s. Per task set: mean over seeds of (mean over its tasks of
# final test return / optimum) ± its standard error, the fewest seeds reaching (≤ 3 mm) on any
# task, and the mean policy shift per update (`mean_policy_shift`).
#   bash docs/results/ppo-shared/sweep.sh '{"epochs":10,"minibatch":160}' '{}'
set -euo pipefail
train=${TRAIN:-target/release/train}
seeds=${SEEDS:-$(seq -s' ' 10 17)}
jobs=${JOBS:-2}
here=$(cd "$(dirname "$0")" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
i=0
for config in "$@"; do
  dir="$work/$(printf %03d "$i")"
  mkdir -p "$dir"
  echo "$config" > "$dir/config.json"
  for s in $seeds; do echo "$s"; done | xargs -P "$jobs" -I{} sh -c \
    '"$0" ppo-shared --seed {} --config "$1/config.json" --checkpoint "$1/ck-{}" --json \
       > "$1/s{}.json" 2>/dev/null' "$train" "$dir"
  i=$((i + 1))
done
python3 "$here/sweep_summary.py" "$here/../fig6-1500/fig6_results.json" "$work"/*
