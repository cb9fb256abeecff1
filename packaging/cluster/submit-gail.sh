#!/usr/bin/env bash
# Submits `train gail` to Slurm as its stages: the PPO stage as a job array of PPO_UNITS
# units, the train stage once all of them succeeded, the evaluation stage as an array of
# EVAL_UNITS units after it, and the merge (the bundle and Fig. 7/8) after those; each waits
# for the one before with --dependency=afterok. At most AT_ONCE tasks of an array run at a
# time. Prints the four job ids.
#
#   packaging/cluster/submit-gail.sh PPO_UNITS EVAL_UNITS AT_ONCE DIR [train gail arguments…]
#   packaging/cluster/submit-gail.sh 24 4 8 /shared/gail --seed 0
#
# DIR must be on storage every node sees. The arguments are the protocol (--tasks, --seed,
# --rounds, --ppo-episodes, --config, --model), the same for every stage. TRAIN (default:
# train on the PATH), GAIL_BUNDLE (default DIR/bundle) and GAIL_FIGURES (default
# BUNDLE-figures) are passed on; extra sbatch options (a partition, an account): SBATCH_ARGS.
set -euo pipefail
if [ $# -lt 4 ]; then
  sed -n '2,15p' "$0" >&2
  exit 2
fi
ppo_units=$1 eval_units=$2 at_once=$3 dir=$4
shift 4
here="$(cd "$(dirname "$0")" && pwd)"
mkdir -p "$dir"
export GAIL_DIR="$dir" GAIL_ARGS="$*"
submit() { # STAGE UNITS DEPENDENCY [sbatch options…]: prints the job id
  local stage=$1 units=$2 after=$3
  shift 3
  local id
  # shellcheck disable=SC2086
  id=$(GAIL_STAGE="$stage" GAIL_UNITS="$units" sbatch --parsable ${SBATCH_ARGS:-} \
    --chdir="$dir" --job-name="gail-$stage" ${after:+--dependency=afterok:$after} \
    --export=ALL "$@" "$here/gail-stage.sbatch")
  echo "${id%%;*}"
}
ppo=$(submit ppo "$ppo_units" "" --array="0-$((ppo_units - 1))%$at_once" \
  --output=gail-ppo-%A_%a.log)
trained=$(submit train "" "$ppo" --output=gail-train-%j.log)
evaluation=$(submit evaluation "$eval_units" "$trained" \
  --array="0-$((eval_units - 1))%$at_once" --output=gail-evaluation-%A_%a.log)
merge=$(submit merge "" "$evaluation" --cpus-per-task=1 --output=gail-merge-%j.log)
echo "ppo $ppo train $trained evaluation $evaluation merge $merge"
