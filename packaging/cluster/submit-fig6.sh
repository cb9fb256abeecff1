#!/usr/bin/env bash
# Submits the Fig. 6 protocol to Slurm as a job array of UNITS units (at most AT_ONCE
# running at a time) and a merge job that waits for all of them (afterok). Prints the two
# job ids.
#
#   packaging/cluster/submit-fig6.sh UNITS AT_ONCE DIR [train fig6 arguments…]
#   packaging/cluster/submit-fig6.sh 12 4 /shared/fig6 --episodes 1500 --seeds 10
#
# DIR must be on storage every node sees. TRAIN (default: train on the PATH) and FIG6_OUT
# (default DIR) are passed on. Extra sbatch options (a partition, an account): SBATCH_ARGS.
set -euo pipefail
if [ $# -lt 3 ]; then
  sed -n '2,12p' "$0" >&2
  exit 2
fi
units=$1 at_once=$2 dir=$3
shift 3
here="$(cd "$(dirname "$0")" && pwd)"
mkdir -p "$dir"
export FIG6_DIR="$dir" FIG6_UNITS="$units" FIG6_ARGS="$*" FIG6_OUT="${FIG6_OUT:-$dir}"
# shellcheck disable=SC2086
array=$(sbatch --parsable ${SBATCH_ARGS:-} --chdir="$dir" --array="0-$((units - 1))%$at_once" \
  --export=ALL "$here/fig6-unit.sbatch")
array=${array%%;*}
# shellcheck disable=SC2086
merge=$(sbatch --parsable ${SBATCH_ARGS:-} --chdir="$dir" --dependency="afterok:$array" \
  --export=ALL "$here/fig6-merge.sbatch")
merge=${merge%%;*}
echo "array $array merge $merge"
