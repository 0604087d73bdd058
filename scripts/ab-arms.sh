# The continuation A/Bs' shared part, sourced by scripts/{continue,reproject,robot-maps,anchor}-ab.sh: each arm is
# trained on from INIT with a fresh optimiser and EMA (`--init`) at one thread, the recipe's flags (BASE_FLAGS) plus
# the arm's own, for at most MINUTES; then every arm's open-loop fidelity on the long run's 12 held-out episodes.
# The sourcing script sets RUNS, RESULTS, STEPS, MINUTES, INIT, START, BASE_FLAGS (an array), and optionally
# TRAIN_EXTRA (more train flags, e.g. --bf16) and FIDELITY_EXTRA (more fidelity flags, e.g. --frames 1).
E="${PYTHON:-.venv/bin/python} -m echoarena"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$RESULTS"

arm() {  # name, then the flags that make it differ (ARM_STEPS=N arm … overrides STEPS for one arm)
    local name=$1
    shift
    mkdir -p "$RUNS/wm-$name"
    $E train --stage pretrain --init "$INIT" --data data/twin_play data/twin_train --val-data data/twin_heldout \
        --vae echoarena/models/twin-codec --patch-size 4 --ee-maps "${BASE_FLAGS[@]}" "$@" \
        --steps "${ARM_STEPS:-$STEPS}" --ckpt-every 100 --max-minutes "$MINUTES" --compile ${TRAIN_EXTRA:-} \
        --quiet --out "$RUNS/wm-$name/pretrain" > "$RUNS/wm-$name/train.out" 2> "$RUNS/wm-$name/train.err"
}

arms_fidelity() {  # RUN:REPORT pairs: each arm's export measured into RESULTS/REPORT.json, one thread each
    cp "$START" "$RESULTS/start.json"  # the export every arm starts from, as the long run's table measured it
    local pair
    for pair in "$@"; do
        $E fidelity --model "$RUNS/wm-${pair%%:*}/pretrain/model" --data data/twin_heldout --episodes 12 --still \
            ${FIDELITY_EXTRA:-} --summary-only --quiet --out "$RESULTS/${pair#*:}.json" &
    done
    wait
    rm -f "$RESULTS"/*.png  # the plots stay with the runs; the table reads the JSON
}
