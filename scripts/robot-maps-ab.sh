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
E="${PYTHON:-.venv/bin/python} -m echoarena"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$RESULTS"
arm() {  # name, steps, then the flags that make it differ
    local name=$1 steps=$2
    shift 2
    mkdir -p "$RUNS/wm-$name"
    $E train --stage pretrain --init "$INIT" --data data/twin_play data/twin_train --val-data data/twin_heldout \
        --vae echoarena/models/twin-codec --patch-size 4 --ee-maps --object-weight 20 --state-conditioning \
        --still-clips 0.1 --reproject "$@" --steps "$steps" --ckpt-every 100 --max-minutes "$MINUTES" --compile \
        --quiet --out "$RUNS/wm-$name/pretrain" > "$RUNS/wm-$name/train.out" 2> "$RUNS/wm-$name/train.err"
}
arm ab-robot-cache 1 --robot-maps  # draws the maps into the cache; the one-step run itself is thrown away
rm -rf "$RUNS/wm-ab-robot-cache"
arm ab-recipe1000 "$STEPS" &
arm ab-robot-maps "$STEPS" --robot-maps &
wait
cp "$START" "$RESULTS/start.json"
for pair in ab-recipe1000:recipe ab-robot-maps:robot-maps; do  # one thread each, side by side
    $E fidelity --model "$RUNS/wm-${pair%%:*}/pretrain/model" --data data/twin_heldout --episodes 12 --still \
        --frames 1 --summary-only --quiet --out "$RESULTS/${pair#*:}.json" &
done
wait
rm -f "$RESULTS"/*.png  # the plots stay with the runs; the table reads the JSON (the frame sheets stay)
${PYTHON:-.venv/bin/python} -m benchmarks.recipe_ab --continued "$RESULTS" --arms robot-maps
