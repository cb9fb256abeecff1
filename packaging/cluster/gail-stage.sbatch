#!/bin/bash
# One stage of `train gail` (GAIL_STAGE: ppo, train, evaluation or merge); ppo and
# evaluation run as job arrays, the unit being the array index. Submitted by submit-gail.sh,
# which chains the stages with --dependency=afterok; by hand, for instance:
#
#   sbatch --array=0-23%8 --export=ALL,GAIL_STAGE=ppo,GAIL_UNITS=24,GAIL_DIR=/shared/gail gail-stage.sbatch
#
# GAIL_DIR    a directory every node sees (the stages' files go there)
# GAIL_STAGE  ppo | train | evaluation | merge
# GAIL_UNITS  how many units the stage is split into (ppo and evaluation: the array's size)
# GAIL_ARGS   the protocol's arguments, the same for every stage (default: the full pipeline)
# GAIL_BUNDLE, GAIL_FIGURES   where the merge writes (default DIR/bundle, BUNDLE-figures)
# TRAIN       the train binary (default: train on the PATH)
#SBATCH --job-name=gail-stage
#SBATCH --cpus-per-task=2
#SBATCH --output=gail-stage-%j.log
set -euo pipefail
: "${GAIL_DIR:?set GAIL_DIR}" "${GAIL_STAGE:?set GAIL_STAGE}"
train="${TRAIN:-train}"
threads=(--threads "${SLURM_CPUS_PER_TASK:-1}")
case "$GAIL_STAGE" in
  ppo | evaluation)
    : "${GAIL_UNITS:?set GAIL_UNITS}" "${SLURM_ARRAY_TASK_ID:?run as a job array}"
    # Word splitting of GAIL_ARGS is wanted: it holds several arguments.
    # shellcheck disable=SC2086
    exec "$train" gail --stage "$GAIL_STAGE" --dir "$GAIL_DIR" \
      --unit "$SLURM_ARRAY_TASK_ID" --units "$GAIL_UNITS" "${threads[@]}" ${GAIL_ARGS:-} ;;
  train)
    # shellcheck disable=SC2086
    exec "$train" gail --stage train --dir "$GAIL_DIR" "${threads[@]}" ${GAIL_ARGS:-} ;;
  merge)
    bundle="${GAIL_BUNDLE:-$GAIL_DIR/bundle}"
    exec "$train" merge "$GAIL_DIR" --bundle "$bundle" --figures "${GAIL_FIGURES:-$bundle-figures}" ;;
  *)
    echo "gail-stage.sbatch: GAIL_STAGE must be ppo, train, evaluation or merge, not $GAIL_STAGE" >&2
    exit 2 ;;
esac
