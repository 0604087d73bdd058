#!/usr/bin/env bash
# The reprojection A/B (README, "The long run"): two arms trained on from the long run's committed export with its
# recipe (--object-weight 20 --state-conditioning --still-clips 0.1), one of them with --reproject (the wrist view's
# conditioning latent warped into every frame's camera pose, echoarena/wm/reprojection.py), side by side at one thread
# each for the same wall time; then both arms' open-loop fidelity on the long run's 12 held-out episodes (`--still`
# too), written under RESULTS, and the table (`python -m benchmarks.recipe_ab --continued RESULTS`).
#   bash scripts/reproject-ab.sh [RUNS] [RESULTS]   # RUNS defaults to runs, RESULTS to benchmarks/results/wm-reproject
# Env: STEPS (2000), MINUTES (75: the wall-time cap that makes the arms equal in CPU time), INIT (the export: the long
# run's step-1401, committed at 96c8f01), START (INIT's own fidelity report). Needs data/twin_play, data/twin_train and
# data/twin_heldout (make twin-data). Both arms start from INIT's weights with a fresh optimiser and EMA (`--init`;
# the reprojection's input columns grown on with zero weights), so they differ only in the flag.
set -euo pipefail
RUNS=${1:-runs}
RESULTS=${2:-benchmarks/results/wm-reproject}
STEPS=${STEPS:-2000}
MINUTES=${MINUTES:-75}
INIT=${INIT:-echoarena/models/twin-joint-pretrain}
START=${START:-benchmarks/results/wm-objects/fidelity-1401-steps1.json}
BASE_FLAGS=(--object-weight 20 --state-conditioning --still-clips 0.1)
source "$(dirname "$0")/ab-arms.sh"
arm ab-objects &  # (runs/wm-objects is the long run's own folder)
arm ab-reproject --reproject &
wait
arms_fidelity ab-objects:objects ab-reproject:reproject
${PYTHON:-.venv/bin/python} -m benchmarks.recipe_ab --continued "$RESULTS"
