#!/usr/bin/env bash
# The hyper-parameter sweep behind PpoConfig's defaults: each configuration (a JSON file with
# any subset of PpoConfig's fields, on one line) on the same hard (task, seed) pairs, final
# test returns.
#   bash docs/results/ppo-sweep.sh '{}' '{"minibatch":320}' '{"learning_rate":3e-4}'
# On several machines (docs/results/units.sh): each runs one unit into a shared directory,
# then the merge prints what the line above prints.
#   bash docs/results/ppo-sweep.sh --unit I --units N --dir DIR '{}' '{"minibatch":320}'
#   bash docs/results/ppo-sweep.sh --merge DIR
# TRAIN (the binary), PAIRS ("TASK,SEED ...") and EPISODES (per run) may be set; every unit
# of one sweep must be given the same.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
source "$here/units.sh"
units_parse "$@"
train=${TRAIN:-target/release/train}
pairs=${PAIRS:-"T0,4 T10,4 T11,2 T9,1 T2,5 T8,6 T4,8 T1,2"}
episodes=${EPISODES:-1500}

# The sweep's lines from the results in DIR, printed only once every one is there.
summary() {
  local dir="$1" protocol out="" j=0 cfg p task seed r sum n
  protocol=$(units_protocol "$dir")
  local sweep_pairs
  sweep_pairs=$(sed -n 's/^pairs //p' <<< "$protocol")
  local configs=()
  mapfile -t configs < <(sed -n 's/^config //p' <<< "$protocol")
  for cfg in "${configs[@]}"; do
    sum=0; n=0
    for p in $sweep_pairs; do
      IFS=, read -r task seed <<< "$p"
      r=$(units_result "$dir" "job-$j.txt")
      out+="$cfg $task seed $seed: $r"$'\n'
      sum=$((sum + r)); n=$((n + 1)); j=$((j + 1))
    done
    out+="$cfg mean over $n runs: $((sum / n))"$'\n'
  done
  printf '%s' "$out"
}

units_begin "[--unit I --units N --dir DIR] CONFIG_JSON... | --merge DIR"
j=0
for cfg in "${units_args[@]}"; do
  for p in $pairs; do
    if units_mine "$j"; then
      IFS=, read -r task seed <<< "$p"
      echo "$cfg" > "$work/c.json"
      r=$("$train" ppo --task "$task" --seed "$seed" --episodes "$episodes" \
            --config "$work/c.json" --checkpoint "$work/ck" --json 2>/dev/null |
          python3 -c 'import json,sys; print(round(json.load(sys.stdin)["final_test_return"]))')
      echo "$r" > "$dir/job-$j.txt.partial"
      mv "$dir/job-$j.txt.partial" "$dir/job-$j.txt"
      echo "ppo-sweep: job $j ($cfg $task seed $seed): $r" >&2
    fi
    j=$((j + 1))
  done
done
{
  echo "sweep ppo-sweep.sh"
  echo "pairs $pairs"
  echo "episodes $episodes"
  echo "version $("$train" --version)"
  for cfg in "${units_args[@]}"; do echo "config $cfg"; done
} | units_end
