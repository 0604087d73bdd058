#!/usr/bin/env bash
# The codec A/B on the re-framed twin (README, "On the re-framed twin"): three shapes of the twin VAE at equal CPU
# time (about 20 min each at 2 threads on a 2-core x86 machine: the step counts differ by each shape's step time),
# then every codec's round trip on the held-out episodes. Needs data/twin_train and data/twin_heldout (make twin-data).
#   bash scripts/codec-ab.sh [OUT]      # OUT defaults to runs/ab-vae
set -euo pipefail
OUT=${1:-runs/ab-vae}
E="${PYTHON:-.venv/bin/python} -m echoarena"
mkdir -p "$OUT"
arm() {  # name steps downsample channels width
    test -f "$OUT/$1/config.json" || $E train-vae --data data/twin_train --out "$OUT/$1" --steps "$2" --batch-size 16 \
        --object-weight 20 --downsample "$3" --latent-channels "$4" --width "$5" --quiet > "$OUT/$1.json"
}
arm ds8-c4-w8 1500 8 4 8
arm ds8-c16-w8 1150 8 16 8
arm ds4-c8-w8 1000 4 8 8
$E vae-eval --vae "$OUT/ds8-c4-w8" "$OUT/ds8-c16-w8" "$OUT/ds4-c8-w8" --data data/twin_heldout > "$OUT/eval.jsonl"
cat "$OUT/eval.jsonl"
