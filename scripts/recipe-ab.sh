#!/usr/bin/env bash
# The world-model recipe A/B on the re-framed twin (README, "The recipe, arm by arm"): each arm is the pre-training
# stage (twin_play, validated on twin_heldout) for the same number of optimiser steps at one thread, two arms at once
# on a 2-core machine (the arms cost the same per step within a few per cent; each run's log.jsonl has its time_s),
# and differs from the base arm in one thing; then every arm's open-loop fidelity on the held-out episodes (3 rounds,
# 24 episodes), the base arm decoded by the decoder-fine-tuned codec, and the sampler-step sweep.
#   bash scripts/recipe-ab.sh [OUT] [STEPS]     # OUT defaults to runs/ab-recipe, STEPS to 200
# Needs data/twin_play and data/twin_heldout (make twin-data) and the codecs in CODEC / CODEC8 (make twin-codec,
# scripts/codec-ab.sh). Seeds are fixed and each arm runs at one thread, so a rerun gives the same models.
set -euo pipefail
OUT=${1:-runs/ab-recipe}
STEPS=${2:-200}
CODEC=${CODEC:-runs/codec/ds4-c8-w8-3k}  # 4× downsampling, 8 channels: 32×32 latents at 128², patch 4
CODEC8=${CODEC8:-runs/ab-vae/ds8-c4-w8}  # 8×, 4 channels: 16×16 latents, patch 2 — the same token count
CODEC_DEC=${CODEC_DEC:-echoarena/models/twin-codec}  # CODEC with its decoder fine-tuned on noised latents
E="${PYTHON:-.venv/bin/python} -m echoarena"
export OMP_NUM_THREADS=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$OUT"
arm() {  # name, then extra train flags
    local name=$1
    shift
    $E train --stage pretrain --data data/twin_play --val-data data/twin_heldout --steps "$STEPS" --ckpt-every 100 \
        --quiet --out "$OUT/$name" "$@" > "$OUT/$name.train.json" 2> "$OUT/$name.train.err"
}
fid() {  # name, then extra fidelity flags
    local name=$1
    shift
    $E fidelity --model "$OUT/$name/model" --data data/twin_heldout --summary-only --quiet \
        --out "$OUT/$name.fidelity$(echo "$*" | tr -d ' -').json" "$@"
}
pair() {  # two arms at once, one thread each: "name|flags" "name|flags"
    local a=$1 b=$2
    arm ${a%%|*} ${a#*|} &
    arm ${b%%|*} ${b#*|} &
    wait
}
pair "base|--vae $CODEC --patch-size 4" "codec8|--vae $CODEC8 --patch-size 2"
pair "xpred|--vae $CODEC --patch-size 4 --prediction-type sample" "ctx2|--vae $CODEC --patch-size 4 --context-frames 2"
arm maps --vae $CODEC --patch-size 4 --ee-maps
# The base arm decoded by the decoder-fine-tuned codec (same encoder, same latents): what the decoder fine-tune adds.
rm -rf "$OUT/base-dec" && mkdir -p "$OUT/base-dec" && cp -r "$OUT/base/model" "$OUT/base-dec/model"
rm -rf "$OUT/base-dec/model/vae" && mkdir "$OUT/base-dec/model/vae"
cp "$CODEC_DEC"/config.json "$CODEC_DEC"/diffusion_pytorch_model.safetensors "$OUT/base-dec/model/vae/"
for n in base codec8 xpred ctx2 maps base-dec; do fid $n; done
for s in 2 4; do fid base --steps $s; done
${PYTHON:-.venv/bin/python} -m benchmarks.recipe_ab --runs "$OUT"
