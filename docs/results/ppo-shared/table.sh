#!/usr/bin/env bash
# How much sharing buys: the shared PPO protocol (`train ppo-shared`, 1500 episodes of each
# task, 10 seeds) on the play set alone and the learn set alone, beside docs/results/fig6-1500's
# per-task protocol and its shared run over all twelve tasks. Per task set: mean over its tasks of
# (mean final test return / optimum), and the fewest seeds reaching (≤ 3 mm) on any task.
#   bash docs/results/ppo-shared/table.sh > docs/results/ppo-shared/table.md
set -euo pipefail
train=${TRAIN:-target/release/train}
seeds=${SEEDS:-10}
jobs=${JOBS:-2}
here=$(cd "$(dirname "$0")" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
declare -A sets=(
  [play]=T8,T9,T10,T11
  [learn]=T0,T1,T2,T3,T4,T5,T6,T7
)
for name in play learn; do
  for s in $(seq 0 $((seeds - 1))); do echo "$name ${sets[$name]} $s"; done
done | xargs -P "$jobs" -n 3 sh -c \
  '"$0" ppo-shared --tasks "$2" --seed "$3" --checkpoint "'"$work"'/ck-$1-$3" --json \
     > "'"$work"'/$1-$3.json" 2>/dev/null' "$train"
python3 "$here/summarise.py" "$work" "$here/../fig6-1500/fig6_results.json"
