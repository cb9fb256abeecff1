#!/bin/bash
# One unit of the Fig. 6 protocol, as one task of a Slurm job array: the unit is the array
# index. Submitted by submit-fig6.sh (which sets the array and the variables below); by hand:
#
#   sbatch --array=0-11%4 --export=ALL,FIG6_DIR=/shared/fig6,FIG6_UNITS=12 fig6-unit.sbatch
#
# FIG6_DIR   a directory every node sees (the units' files go there)
# FIG6_UNITS how many units the protocol is split into (the array's size)
# FIG6_ARGS  the protocol's arguments, the same for every unit (default: the full protocol)
# TRAIN      the train binary (default: train on the PATH)
#SBATCH --job-name=fig6-unit
#SBATCH --cpus-per-task=2
#SBATCH --output=fig6-unit-%A_%a.log
set -euo pipefail
: "${FIG6_DIR:?set FIG6_DIR}" "${FIG6_UNITS:?set FIG6_UNITS}" "${SLURM_ARRAY_TASK_ID:?run as a job array}"
# Word splitting of FIG6_ARGS is wanted: it holds several arguments.
# shellcheck disable=SC2086
exec "${TRAIN:-train}" fig6 --out "$FIG6_DIR" \
  --unit "$SLURM_ARRAY_TASK_ID" --units "$FIG6_UNITS" \
  --threads "${SLURM_CPUS_PER_TASK:-1}" ${FIG6_ARGS:-}
