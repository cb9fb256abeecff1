#!/bin/bash
# The merge after every unit of the array succeeded (submit-fig6.sh submits it with
# --dependency=afterok:ARRAY_JOB_ID): the outputs of the one-machine `train fig6`, byte for
# byte, into FIG6_OUT (default FIG6_DIR). A missing or foreign unit fails it, with the reason
# in its log, and nothing partial is written.
#SBATCH --job-name=fig6-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=fig6-merge-%j.log
set -euo pipefail
: "${FIG6_DIR:?set FIG6_DIR}"
exec "${TRAIN:-train}" merge "$FIG6_DIR" --out "${FIG6_OUT:-$FIG6_DIR}"
