#!/usr/bin/env bash
# The anchor A/B (README, "The long run"): two arms trained on from the shipped joint model (the long run's step-7300
# export) with its recipe, one of them with --anchor (every frame also sees the episode's first latent, the real
# first observation the arena always has: a memory of what the arm later hides — in the headline's frames the plate
# fades once the arm has passed over it), side by side at one thread each for the same wall time; then both arms'
# open-loop fidelity on the long run's 12 held-out episodes (`--still` too), written under RESULTS, and the table
# (`python -m benchmarks.recipe_ab --continued RESULTS --arms anchor`).
#   bash scripts/anchor-ab.sh [RUNS] [RESULTS]   # RUNS defaults to runs, RESULTS to benchmarks/results/wm-anchor
# Env: STEPS (2000), MINUTES (60: the wall-time cap that makes the arms equal in CPU time), INIT (the export), START
# (INIT's own fidelity report: its card's). Needs data/twin_play, data/twin_train and data/twin_heldout (make
# twin-data). Both arms start from INIT's weights with a fresh optimiser and EMA (`--init`; the anchor's input columns
# grown on with zero weights), so they differ only in the flag. A rerun resumes each arm in its run folder.
set -euo pipefail
RUNS=${1:-runs}
RESULTS=${2:-benchmarks/results/wm-anchor}
STEPS=${STEPS:-2000}
MINUTES=${MINUTES:-60}
INIT=${INIT:-echoarena/models/twin-joint}
START=${START:-echoarena/models/twin-joint/fidelity.json}
BASE_FLAGS=(--object-weight 20 --state-conditioning --still-clips 0.1 --reproject)
TRAIN_EXTRA=$(${PYTHON:-.venv/bin/python} -c "import torch; print('--bf16' if torch.cpu._is_amx_tile_supported() else '')")
source "$(dirname "$0")/ab-arms.sh"
arm ab-recipe7300 &
arm ab-anchor --anchor &
wait
arms_fidelity ab-recipe7300:recipe ab-anchor:anchor
${PYTHON:-.venv/bin/python} -m benchmarks.recipe_ab --continued "$RESULTS" --arms anchor
