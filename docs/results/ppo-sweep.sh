#!/usr/bin/env bash
# The hyper-parameter sweep behind PpoConfig's defaults: each configuration (a JSON file with
# any subset of PpoConfig's fields) on the same hard (task, seed) pairs, final test returns.
#   bash docs/results/ppo-sweep.sh '{}' '{"minibatch":320}' '{"learning_rate":3e-4}'
set -euo pipefail
train=${TRAIN:-target/release/train}
pairs=${PAIRS:-"T0,4 T10,4 T11,2 T9,1 T2,5 T8,6 T4,8 T1,2"}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for cfg in "$@"; do
  echo "$cfg" > "$work/c.json"
  sum=0; n=0
  for p in $pairs; do
    IFS=, read -r task seed <<< "$p"
    r=$("$train" ppo --task "$task" --seed "$seed" --config "$work/c.json" \
          --checkpoint "$work/ck" --json 2>/dev/null |
        python3 -c 'import json,sys; print(round(json.load(sys.stdin)["final_test_return"]))')
    echo "$cfg $task seed $seed: $r"
    sum=$((sum + r)); n=$((n + 1))
  done
  echo "$cfg mean over $n runs: $((sum / n))"
done
