#!/usr/bin/env bash
# The shared protocol's update settings on held-out seeds (10–17 unless SEEDS says otherwise;
# docs/results/fig6-1500 runs seeds 0–9): one line per setting, each a JSON of `PpoConfig`
# fields over `PpoConfig::shared`'s (on one line). Per task set: mean over seeds of (mean over
# its tasks of final test return / optimum) ± its standard error, the fewest seeds reaching
# (≤ 3 mm) on any task, and the mean policy shift per update (`mean_policy_shift`).
#   bash docs/results/ppo-shared/sweep.sh '{"epochs":10,"minibatch":160}' '{}'
# On several machines (docs/results/units.sh): each runs one unit into a shared directory,
# then the merge prints what the line above prints.
#   bash docs/results/ppo-shared/sweep.sh --unit I --units N --dir DIR CONFIG...
#   bash docs/results/ppo-shared/sweep.sh --merge DIR
# TRAIN (the binary), SEEDS, EPISODES (of each task) and JOBS (runs at once on this machine)
# may be set; every unit of one sweep must be given the same TRAIN, SEEDS and EPISODES.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
source "$here/../units.sh"
units_parse "$@"
train=${TRAIN:-target/release/train}
seeds=${SEEDS:-$(seq -s' ' 10 17)}
episodes=${EPISODES:-1500}
jobs=${JOBS:-2}

# The table from the results in DIR, printed only once every one is there.
summary() {
  local dir="$1" protocol i s
  protocol=$(units_protocol "$dir")
  local sweep_seeds count
  sweep_seeds=$(sed -n 's/^seeds //p' <<< "$protocol")
  count=$(grep -c '^config ' <<< "$protocol")
  local settings=()
  for i in $(seq 0 $((count - 1))); do
    local setting="$dir/$(printf %03d "$i")"
    units_result "$setting" config.json > /dev/null
    for s in $sweep_seeds; do units_result "$setting" "s$s.json" > /dev/null; done
    settings+=("$setting")
  done
  python3 "$here/sweep_summary.py" "$here/../fig6-1500/fig6_results.json" "${settings[@]}"
}

units_begin "[--unit I --units N --dir DIR] CONFIG_JSON... | --merge DIR"
i=0 j=0
for config in "${units_args[@]}"; do
  setting="$dir/$(printf %03d "$i")"
  mkdir -p "$setting"
  echo "$config" > "$setting/config.json"
  for s in $seeds; do
    if units_mine "$j"; then echo "$setting $s"; fi
    j=$((j + 1))
  done
  i=$((i + 1))
done | SWEEP_EPISODES="$episodes" SWEEP_WORK="$work" xargs -r -P "$jobs" -n 2 sh -c \
  '"$0" ppo-shared --seed "$2" --episodes "$SWEEP_EPISODES" --config "$1/config.json" \
     --checkpoint "$SWEEP_WORK/ck-$(basename "$1")-$2" --json > "$1/s$2.json.partial" 2>/dev/null \
   && mv "$1/s$2.json.partial" "$1/s$2.json" \
   && echo "sweep: $(basename "$1") seed $2 done" >&2' "$train"
{
  echo "sweep ppo-shared/sweep.sh"
  echo "seeds $seeds"
  echo "episodes $episodes"
  echo "version $("$train" --version)"
  for config in "${units_args[@]}"; do echo "config $config"; done
} | units_end
