#!/bin/bash
# The paper's experiment suite as a Slurm job array: one shard per array task, each its own
# process and directory; Slurm does all the scheduling (retries, placement), we do none.
#
#   sbatch deploy/slurm/experiments.sbatch                  # 16 shards (the --array below)
#   sbatch --array=3 deploy/slurm/experiments.sbatch        # redo shard 3 of the 16
#   sbatch --dependency=afterok:<jobid> deploy/slurm/merge.sbatch
#
# A task that is preempted or fails can simply be resubmitted (`sbatch --array=<i> ...`): a
# rerun skips the runs already in its directory and redoes a half-written last line.
#SBATCH --job-name=pachs-paper
#SBATCH --array=0-15
#SBATCH --cpus-per-task=8
#SBATCH --mem=8G
#SBATCH --time=24:00:00
#SBATCH --output=pachs-paper-%A_%a.out
set -euo pipefail
# The number of shards: fixed (not SLURM_ARRAY_TASK_COUNT), so that a resubmitted single task
# still names its shard of the same 16. Keep it equal to the --array range above.
SHARDS=${PACHS_SHARDS:-16}
OUT=${PACHS_RESULTS:-$PWD/results/paper}
PACHS=${PACHS_BIN:-pachs}
mkdir -p "$OUT"
exec "$PACHS" experiments run --suite paper \
    --shard "${SLURM_ARRAY_TASK_ID}/${SHARDS}" \
    --threads "${SLURM_CPUS_PER_TASK}" \
    --out "$OUT/shard-${SLURM_ARRAY_TASK_ID}" --quiet
