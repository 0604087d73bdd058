#!/usr/bin/env bash
# The continuation A/B (README, "The long run"): arms trained on from the long run's committed export, each
# differing from the plain arm in its flags, all three at once at one thread each on a 2-core machine for the same
# wall time; then each arm's open-loop fidelity on the same 12 held-out episodes as the long run's table (`--still`
# too), written under RESULTS, and the table (`python -m benchmarks.recipe_ab --continued RESULTS`).
#   bash scripts/continue-ab.sh [RUNS] [RESULTS]   # RUNS defaults to runs, RESULTS to benchmarks/results/wm-continue
# Env: STEPS (1000), MINUTES (115: the wall-time cap that makes the arms equal in CPU time), INIT (the export),
# START (INIT's own fidelity report). The committed results started from the plain long run's step-2957 export, which
# was echoarena/models/twin-joint-pretrain until commit 07df288 (`git show 07df288:…` or `git worktree add … 07df288`
# gives it back); once the combined long run ships its export there, pass INIT and START to rerun the A/B as it was.
# Needs data/twin_play, data/twin_train and data/twin_heldout (make twin-data). Every arm starts from INIT's weights
# with a fresh optimiser and EMA (`--init`), so the arms differ only in their flag.
set -euo pipefail
RUNS=${1:-runs}
RESULTS=${2:-benchmarks/results/wm-continue}
STEPS=${STEPS:-1000}
MINUTES=${MINUTES:-115}
INIT=${INIT:-echoarena/models/twin-joint-pretrain}
START=${START:-benchmarks/results/wm-long/fidelity-2957-steps1.json}
BASE_FLAGS=()
source "$(dirname "$0")/ab-arms.sh"
arm plain &
arm objw --object-weight 20 &
arm state --state-conditioning --still-clips 0.1 &
wait
arms_fidelity plain:plain objw:objw20 state:state-still
${PYTHON:-.venv/bin/python} -m benchmarks.recipe_ab --continued "$RESULTS"
