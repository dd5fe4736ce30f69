#!/usr/bin/env bash
# The paper's closed-loop cells in ManiSkill PushT-v1: PACHS, parallel and single rollout on
# the fixed goal, random goals and obstacles, seeded episodes (3 s budgets, horizon 10, within
# ManiSkill's 100 steps), resumable: episodes already in $OUT/runs are skipped, so a run that
# was stopped goes on where it was. The cells fill in rounds (PACHS on the fixed goal first,
# then every cell a slice of seeds at a time), so that a stopped suite leaves every cell
# measured on the same seeds. Then the table and the plot. Hours on 2 cores; in the
# background:
#
#   nohup bridges/maniskill/suite.sh > maniskill_suite.log 2>&1 &
#
# ROUNDS="0-19 20-49 50-99" sets the slices; ALGOS / VARIANTS pick cells; PACHS_BIN pins the
# binary (else run.sh builds target/release/pachs when the sources are newer).
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
OUT="${OUT:-$ROOT/docs/maniskill}"
mkdir -p "$OUT/runs"
cell() {
    local variant=$1 algo=$2 seeds=$3
    echo "== $variant $algo (seeds $seeds)" >&2
    "$HERE/run.sh" --variant "$variant" --seeds "$seeds" --algo "$algo" --budget-s 3 --horizon 10 \
        --out "$OUT/runs/${variant}_${algo}.jsonl" --progress > /dev/null
}
FIRST="${FIRST:-fixed:pachs:0-99}"
[[ -n "$FIRST" ]] && cell ${FIRST//:/ }
for seeds in ${ROUNDS:-0-19 20-49 50-99}; do
    for variant in ${VARIANTS:-fixed obstacles random}; do
        for algo in ${ALGOS:-pachs single-rollout parallel-rollout}; do
            cell "$variant" "$algo" "$seeds"
        done
    done
done
source "$HERE/env.sh"
python "$HERE/report.py" "$OUT/runs" --md "$OUT/table.md" --svg "$OUT/success_vs_step.svg"
