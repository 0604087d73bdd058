#!/usr/bin/env bash
# The robot-maps A/B (README, "The arm the model cannot draw"): two arms trained on from the long run's committed
# step-1000 export with its recipe (--object-weight 20 --state-conditioning --still-clips 0.1 --reproject), one of
# them with --robot-maps (the robot drawn by MuJoCo at every frame's commanded joints into each view,
# echoarena/wm/robot_maps.py), side by side at one thread each for the same wall time; then both arms' open-loop
# fidelity on the long run's 12 held-out episodes (`--still` too, and a frame sheet of the first one), written under
# RESULTS, and the table (`python -m benchmarks.recipe_ab --continued RESULTS --arms robot-maps`).
#   bash scripts/robot-maps-ab.sh [RUNS] [RESULTS]   # RUNS defaults to runs, RESULTS to benchmarks/results/wm-robot-maps
# Env: STEPS (2000), MINUTES (75: the wall-time cap that makes the arms equal in CPU time), INIT (the export: the long
# run's step-1000, committed at 442b101), START (INIT's own fidelity report). Needs data/twin_play, data/twin_train
# and data/twin_heldout (make twin-data). The robot maps of every recorded frame are drawn once first (into the latent
# cache, ~20 min at one thread), so that neither arm's clock runs while the other draws; both arms start from INIT's
# weights with a fresh optimiser and EMA (`--init`; the maps' input columns grown on with zero weights), so they
# differ only in the flag.
set -euo pipefail
RUNS=${1:-runs}
RESULTS=${2:-benchmarks/results/wm-robot-maps}
STEPS=${STEPS:-2000}
MINUTES=${MINUTES:-75}
INIT=${INIT:-echoarena/models/twin-joint-pretrain}
START=${START:-echoarena/models/twin-joint-pretrain/fidelity.json}
BASE_FLAGS=(--object-weight 20 --state-conditioning --still-clips 0.1 --reproject)
FIDELITY_EXTRA="--frames 1"
source "$(dirname "$0")/ab-arms.sh"
ARM_STEPS=1 arm ab-robot-cache --robot-maps  # draws the maps into the cache; the one-step run itself is thrown away
rm -rf "$RUNS/wm-ab-robot-cache"
arm ab-recipe1000 &
arm ab-robot-maps --robot-maps &
wait
arms_fidelity ab-recipe1000:recipe ab-robot-maps:robot-maps  # (the frame sheets stay)
${PYTHON:-.venv/bin/python} -m benchmarks.recipe_ab --continued "$RESULTS" --arms robot-maps
