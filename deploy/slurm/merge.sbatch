#!/bin/bash
# Joins the shard directories of deploy/slurm/experiments.sbatch and writes the report.
#SBATCH --job-name=pachs-paper-merge
#SBATCH --cpus-per-task=1
#SBATCH --time=00:30:00
set -euo pipefail
OUT=${PACHS_RESULTS:-$PWD/results/paper}
PACHS=${PACHS_BIN:-pachs}
"$PACHS" experiments merge --out "$OUT/all" "$OUT"/shard-*
"$PACHS" experiments report "$OUT/all"
