# Two commands do all of the set-up on a fresh machine:
#   make demo   - the main job on the embedded default (writes to out/demo and prints what it wrote)
#   make test   - the whole test suite (it also installs the optional LeRobot adapter's packages)
# Both create .venv on first use and install only what is missing: torch 2.13.0 first (so this machine's CPU wheel
# is used and the project's torch range pulls nothing bigger), then the project with its test extras.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.echoarena-installed
export MUJOCO_GL ?= egl

.PHONY: headline-first headline-next headline-joint headline-again twin-world-model-long ship-twin-pretrain ship-twin-joint twin-baselines ship-twin-baselines demo test lint setup clean-venv twin-data twin-vae twin-codec twin-world-model ship-twin-model judge-data twin-judge \
	ship-twin-judge policy-data twin-policies ship-twin-policies headline headline-carry evaluation

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install --disable-pip-version-check -q torch==2.13.0
	$(PY) -m pip install --disable-pip-version-check -q -e '.[test]'
	@touch $(STAMP)

# The optional LeRobot adapter's packages (tests/test_lerobot_policy.py): LeRobot pins an older torch, so it is not a
# plain extra; the script installs it without replacing anything (see its header).
LEROBOT_STAMP := $(VENV)/.echoarena-lerobot-installed
$(LEROBOT_STAMP): $(STAMP) scripts/install-lerobot.sh
	bash scripts/install-lerobot.sh $(PY)
	@touch $(LEROBOT_STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(PY) -m echoarena demo --out out/demo

test: $(STAMP) $(LEROBOT_STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean-venv:
	rm -rf $(VENV)

# The first twin world-model recipe, end to end (about two hours on 2 CPU cores), now the recipe A/Bs' baseline: the
# shipped models come from the long run below (`twin-world-model-long`, `twin-baselines`).
#   make twin-world-model                      # joint interface
#   make twin-world-model INTERFACE=ee_pose    # Ctrl-World-style baseline; INTERFACE=ee_delta for IRASim-style
# Each step resumes if interrupted; data and the VAE are shared between interfaces.
INTERFACE ?= joint
DATA ?= data
RUNS ?= runs
ECHO := $(PY) -m echoarena

twin-data: $(STAMP)
	$(ECHO) twin generate --task all --episodes 50 --seed 0 --out $(DATA)/twin_train --quiet
	$(ECHO) twin generate --task-agnostic --episodes 60 --seed 500000 --out $(DATA)/twin_play --quiet
	$(ECHO) twin generate --task all --episodes 6 --seed 900000 --out $(DATA)/twin_heldout --quiet
	$(ECHO) twin generate --task all --episodes 25 --seed 700000 --recolour --out $(DATA)/twin_recolour --quiet

# The codec weights task-object pixels (--object-weight, default 20): without it the cubes vanish in its round
# trip (object IoU 0.012 vs 0.617 on held-out frames) and no world model on its latents can show them.
VAE ?= $(RUNS)/vae-obj20
twin-vae: twin-data
	test -f $(VAE)/config.json || $(ECHO) train-vae --data $(DATA)/twin_train --out $(VAE) \
		--steps 2000 --batch-size 16 --object-weight 20

# The re-framed twin's codec (README, "On the re-framed twin"): 4x downsampling, 8 latent channels, in the stages it
# was trained in (the second stage was cut at step 975 of its 2000-step schedule, which --stop-after replays), then
# its decoder alone fine-tuned on noised latents; its card measures it on the held-out episodes.
CODEC ?= $(RUNS)/codec
twin-codec: twin-data
	test -f $(CODEC)/ds4-c8-w8/config.json || $(ECHO) train-vae --data $(DATA)/twin_train --out $(CODEC)/ds4-c8-w8 \
		--steps 1000 --batch-size 16 --object-weight 20 --downsample 4 --latent-channels 8 --width 8 --quiet
	test -f $(CODEC)/ds4-c8-w8-3k/config.json || $(ECHO) train-vae --data $(DATA)/twin_train \
		--out $(CODEC)/ds4-c8-w8-3k --init $(CODEC)/ds4-c8-w8 --steps 2000 --lr 5e-4 --batch-size 16 \
		--object-weight 20 --stop-after 975 --quiet
	test -f $(CODEC)/ds4-c8-w8-dec/config.json || $(ECHO) train-vae --data $(DATA)/twin_train \
		--out $(CODEC)/ds4-c8-w8-dec --init $(CODEC)/ds4-c8-w8-3k --decoder-only --latent-noise 0.25 --steps 600 \
		--lr 3e-4 --batch-size 16 --object-weight 20 --quiet
	$(ECHO) vae-eval --vae $(CODEC)/ds4-c8-w8-3k $(CODEC)/ds4-c8-w8-dec --data $(DATA)/twin_heldout --card

# The shipped codec's decoder fine-tuned longer (issue 23, gate 2: a held-out round trip of 30 dB), the same recipe in
# three more stages (1200 + 1500 + 1000 steps, ~2.2 h at one thread): decoder only, so its latents are the shipped
# codec's and every world model trained on them decodes through it as is (their resume check compares the encoder
# side). Kept as the candidate echoarena/models/twin-codec-next with its card; each stage's record carries the stages
# before it, so the card survives their folders. A stage is skipped once its folder exists, and the whole recipe once
# the candidate is the last stage's result. The fifth stage (600 steps, ~13 min at two threads) also decodes half of
# each batch from blends of two nearby latents of one view (--latent-blend 0.5; README, "More push scenes, and what
# paints the cube green"); the committed candidate's fifth stage was the same command from the fourth stage's copy
# in CODEC_NEXT (its card records it), into runs/codec/dec-blend.
CODEC_NEXT := echoarena/models/twin-codec-next
DEC_FLAGS := --decoder-only --latent-noise 0.25 --lr 3e-4 --batch-size 16 --object-weight 20 --quiet
.PHONY: twin-codec-next
twin-codec-next: twin-data
	if grep -qs -- '--latent-blend 0.5' $(CODEC_NEXT)/training.json; then \
		echo "$(CODEC_NEXT) is already the last stage's result"; exit 0; fi; set -e; \
	test -f $(CODEC)/ds4-c8-w8-dec2/config.json || OMP_NUM_THREADS=1 $(ECHO) train-vae --data $(DATA)/twin_train \
		--out $(CODEC)/ds4-c8-w8-dec2 --init echoarena/models/twin-codec --steps 1200 $(DEC_FLAGS); \
	test -f $(CODEC)/ds4-c8-w8-dec3/config.json || OMP_NUM_THREADS=1 $(ECHO) train-vae --data $(DATA)/twin_train \
		--out $(CODEC)/ds4-c8-w8-dec3 --init $(CODEC)/ds4-c8-w8-dec2 --steps 1500 $(DEC_FLAGS); \
	test -f $(CODEC)/ds4-c8-w8-dec4/config.json || OMP_NUM_THREADS=1 $(ECHO) train-vae --data $(DATA)/twin_train \
		--out $(CODEC)/ds4-c8-w8-dec4 --init $(CODEC)/ds4-c8-w8-dec3 --steps 1000 $(DEC_FLAGS); \
	test -f $(CODEC)/ds4-c8-w8-dec5/config.json || $(ECHO) train-vae --data $(DATA)/twin_train \
		--out $(CODEC)/ds4-c8-w8-dec5 --init $(CODEC)/ds4-c8-w8-dec4 --steps 600 --latent-blend 0.5 $(DEC_FLAGS); \
	rm -rf $(CODEC_NEXT); cp -r $(CODEC)/ds4-c8-w8-dec5 $(CODEC_NEXT); \
	$(ECHO) vae-eval --vae $(CODEC_NEXT) --data $(DATA)/twin_heldout --card

# WM_RUN names the fine-tuning run (its pre-training run is WM_RUN-pretrain), so a new recipe can train beside an old one.
WM_RUN ?= $(RUNS)/twin-$(INTERFACE)
twin-world-model: twin-vae
	$(ECHO) train --stage pretrain --interface $(INTERFACE) --data $(DATA)/twin_play \
		--val-data $(DATA)/twin_heldout --vae $(VAE) --out $(WM_RUN)-pretrain --quiet
	$(ECHO) train --stage finetune --interface $(INTERFACE) --data $(DATA)/twin_train \
		--val-data $(DATA)/twin_heldout --vae $(VAE) --init $(WM_RUN)-pretrain \
		--out $(WM_RUN) --quiet
	$(ECHO) fidelity --model $(WM_RUN) --data $(DATA)/twin_heldout \
		--out $(WM_RUN)/fidelity.json --card --summary-only --quiet

# The re-framed twin's long world-model pre-training, in legs of LONG_MINUTES: the continuation A/B's two levers at
# once (README, "continue-ab": --object-weight 20 keeps the objects, --state-conditioning with held-still clips holds
# a still arm) and the reprojection A/B's --reproject (README, "reproject-ab"). Its history, in run folders: the plain
# long run (runs/wm-long, to step 2957), the objects run (runs/wm-objects, from that export), the reprojection A/B's
# arm (runs/wm-ab-reproject, to step 7300: that export is the shipped default `joint` model, JOINT_MODEL, which the
# headline ran); then the anchor A/B's recipe arm (README, "anchor-ab"): the same recipe trained on from JOINT_MODEL
# with `--init` (a fresh optimiser), in runs/wm-ab-recipe7300/pretrain, to step 5684; since then the pushforward A/B's
# arm (README, "pushforward-ab"): that export trained on with `--init` (a fresh optimiser) and --pushforward 2, to
# step 674 of its stage; since then the recolour A/B's arm (README, "repainted"): that export trained on with `--init`
# on the data plus WM_DATA's recoloured episodes (twin generate --recolour), to step 550 of its stage; since then the
# push A/B's control (README, "repainted": that export trained on with `--init` on WM_DATA), the run this target goes
# on with (step 2677 of its stage, its last leg in bf16; README, "A cool-down of the long run"). The same command resumes it in LONG_RUN; on a new machine, where LONG_RUN is gone, it
# continues from the run's committed fp16 export LONG_EXPORT (`make ship-twin-pretrain`: its latest export, card
# included; no optimiser state). The first leg on a machine encodes the datasets' latents (about 30 minutes on 2
# cores).
JOINT_MODEL := echoarena/models/twin-joint
LONG_RUN ?= $(RUNS)/ab-push/control
# The world models' training data: the task episodes, play, and the task episodes with their cubes recoloured (in the
# plain tasks each colour has one role, and a model trained on them alone repaints a pushed blue cube green)
WM_DATA := $(DATA)/twin_play $(DATA)/twin_train $(DATA)/twin_recolour
LONG_STEPS ?= 20000
LONG_MINUTES ?= 140
LONG_FLAGS := --object-weight 20 --state-conditioning --still-clips 0.1 --reproject --pushforward 2
# torch.compile (needs g++; ~70 s per leg): 1.2-1.3x per bf16 step, ~1.0x in float32 now that the eager linear layers
# pick their kernel (benchmarks.train_step); LONG_COMPILE= trains eagerly
LONG_COMPILE ?= --compile
# Mixed precision (`--bf16`: the forward pass in bfloat16) where the CPU has bfloat16 instructions, AMX matrix units
# or AVX-512 BF16 (BENCHMARKS.md, "train-step": 1.9x per step on an AVX-512 BF16 EPYC; 2.3x on an AMX Xeon at commit
# cbc9ae7), float32 elsewhere (a CPU with neither runs a bfloat16 matmul far slower than a float32 one); LONG_BF16=
# trains in float32.
LONG_BF16 ?= $(shell $(PY) -c "import torch; c = torch.cpu; print('--bf16' if c._is_amx_tile_supported() or c._is_avx512_bf16_supported() else '')" 2>/dev/null)
LONG_EXPORT := echoarena/models/twin-joint-next
twin-world-model-long: twin-data
	$(ECHO) train --stage pretrain --init $(LONG_EXPORT) --data $(WM_DATA) --val-data $(DATA)/twin_heldout \
		--vae echoarena/models/twin-codec --patch-size 4 --ee-maps $(LONG_FLAGS) \
		--steps $(LONG_STEPS) --ckpt-every 50 --max-minutes $(LONG_MINUTES) $(LONG_COMPILE) $(LONG_BF16) --quiet --out $(LONG_RUN) \
		--resume-from $(LONG_EXPORT)

# A cool-down stage of the long run (the stable-then-decay schedule): its committed export trained on with `--init`
# (a fresh optimiser), the same recipe and data, the lr falling from WM_COOL_LR to 0 on a cosine over WM_COOL_STEPS
# (`--lr-schedule cosine`), in WM_COOL_RUN; resumable with the same command (LONG_MINUTES a leg). The long run itself
# goes on at its constant lr in LONG_RUN (a run refuses to resume from an export another lr schedule made): a cooled
# export is a branch of it, a model to ship (README, "A cool-down of the long run": from step 729, 480 steps, 27 min).
WM_COOL_RUN ?= $(RUNS)/wm-cool
WM_COOL_STEPS ?= 480
WM_COOL_LR ?= 2e-4
.PHONY: twin-world-model-cool
twin-world-model-cool: twin-data
	$(ECHO) train --stage pretrain --init $(LONG_EXPORT) --data $(WM_DATA) --val-data $(DATA)/twin_heldout \
		--vae echoarena/models/twin-codec --patch-size 4 --ee-maps $(LONG_FLAGS) --lr $(WM_COOL_LR) --lr-schedule cosine \
		--steps $(WM_COOL_STEPS) --ckpt-every 40 --max-minutes $(LONG_MINUTES) $(LONG_COMPILE) $(LONG_BF16) --quiet \
		--out $(WM_COOL_RUN)

# Commit point of the long run: its latest export (EMA DiT in fp16, codec, card), what a new machine resumes from.
ship-twin-pretrain:
	test -f $(LONG_RUN)/model/echoarena.json
	rm -rf $(LONG_EXPORT)
	cp -r $(LONG_RUN)/model $(LONG_EXPORT)

# The long run's export as the shipped default `joint` model, decoding through the candidate codec's fine-tuned
# decoder (swap-decoder: same encoder, so the same latents; its fidelity measured again on its card, on all 24
# held-out episodes: the first 12, which the earlier cards measured, are two of the four tasks, not the push scenes):
# then the baselines, the judge and the headline's arena episodes are made again from it (make twin-baselines
# ship-twin-baselines twin-judge ship-twin-judge headline-again).
# SHIP_JOINT_FROM names another export to ship so (the cool-down's: make ship-twin-joint
# SHIP_JOINT_FROM=runs/wm-cool-2677/model; README, "The cooled model on the headline").
SHIP_JOINT_FROM ?= $(LONG_EXPORT)
ship-twin-joint:
	test -f $(SHIP_JOINT_FROM)/echoarena.json
	test -f $(CODEC_NEXT)/config.json
	rm -rf $(JOINT_MODEL)
	cp -r $(SHIP_JOINT_FROM) $(JOINT_MODEL)
	$(ECHO) swap-decoder --model $(JOINT_MODEL) --vae $(CODEC_NEXT)
	$(ECHO) fidelity --model $(JOINT_MODEL) --data $(DATA)/twin_heldout --still --frames 1 --card \
		--summary-only --quiet --out $(JOINT_MODEL)/fidelity.json

# The headline's two baselines on the re-framed twin (Ctrl-World-style absolute poses, IRASim-style deltas): the long
# run's committed export with its action input layer learned anew for each interface (`--init` across interfaces:
# the video layers carry over, the normalisation is refitted), then BASE_STEPS of the same recipe on the same data, so
# that all three arenas share the pre-training and the codec (~40 min each at 2 threads alone; each resumes in its
# run), then each one's fidelity on its card. BASE_ONLY=ee_pose trains one (two jobs side by side: one thread each).
# The shipped baselines come from the candidate twin-joint-next (the same DiT that `make ship-twin-joint` ships):
# make twin-baselines JOINT_MODEL=echoarena/models/twin-joint-next, 600 steps each (side by side at one thread ~8.3 s a
# step; one alone at 2 threads ~4 s, after ~18 min encoding the latents on a new machine), in BASE_RUN.
BASE_RUN ?= $(RUNS)/base-next
BASE_STEPS ?= 600
BASE_ONLY ?= ee_pose ee_delta
twin-baselines: twin-data
	for i in $(BASE_ONLY); do $(ECHO) train --stage pretrain --interface $$i --data $(WM_DATA) \
		--val-data $(DATA)/twin_heldout --vae echoarena/models/twin-codec --patch-size 4 --ee-maps \
		$(LONG_FLAGS) --init $(JOINT_MODEL) --steps $(BASE_STEPS) --ckpt-every 100 --quiet --out $(BASE_RUN)/$$i \
		$(LONG_COMPILE) $(LONG_BF16) || exit 1; \
		test -f $(BASE_RUN)/$$i/model/fidelity.json || $(ECHO) fidelity --model $(BASE_RUN)/$$i/model \
		--data $(DATA)/twin_heldout --episodes 12 --still --card --summary-only --quiet \
		--out $(BASE_RUN)/$$i/model/fidelity.json > /dev/null || exit 1; done

# The baselines' exports (with their cards) in place of the shipped ones, decoding through the candidate codec's
# decoder as `make ship-twin-joint` gives the default (the same codec in all three arenas), their fidelity measured
# again on their cards (all 24 held-out episodes, as the default's). BASE_ONLY=ee_delta ships one (the other's run
# may be gone on a new machine once it has shipped).
ship-twin-baselines:
	for i in $(BASE_ONLY); do test -f $(BASE_RUN)/$$i/model/fidelity.json || \
		{ echo "no $(BASE_RUN)/$$i/model/fidelity.json: make twin-baselines first"; exit 1; }; done
	for i in $(BASE_ONLY); do rm -rf echoarena/models/twin-$$i && \
		cp -r $(BASE_RUN)/$$i/model echoarena/models/twin-$$i && \
		$(ECHO) swap-decoder --model echoarena/models/twin-$$i --vae $(CODEC_NEXT) && \
		$(ECHO) fidelity --model echoarena/models/twin-$$i --data $(DATA)/twin_heldout --still --card \
		--summary-only --quiet --out echoarena/models/twin-$$i/fidelity.json > /dev/null || exit 1; done

# Copy a model of the first recipe (with its card and fidelity report) into the package in place of the shipped one.
ship-twin-model:
	rm -rf echoarena/models/twin-$(INTERFACE)
	mkdir -p echoarena/models
	cp -r $(WM_RUN)/model echoarena/models/twin-$(INTERFACE)
	cp $(WM_RUN)/fidelity.json $(WM_RUN)/fidelity.png echoarena/models/twin-$(INTERFACE)/

# The frame judge of world-model episodes (about 15 minutes): more twin task episodes to learn from and to measure
# agreement on, then training with half the clips through the world model's VAE, then its card.
judge-data: $(STAMP)
	$(ECHO) twin generate --task all --episodes 60 --seed 700000 --out $(DATA)/judge_train --quiet
	$(ECHO) twin generate --task all --episodes 25 --seed 800000 --out $(DATA)/judge_heldout --quiet

# Successes at slower expert speeds (about 6 minutes): a slow policy's late finish is still a success, and with the
# default speeds alone a judge can learn otherwise; slow experts rarely stack both cubes, so that task keeps what its
# attempts give (--keep-short).
judge-data-slow: $(STAMP)
	$(ECHO) twin generate --task all --episodes 30 --seed 750000 --success-speeds 0.75,0.9 --keep-short \
		--out $(DATA)/judge_train_slow --quiet

# The judge also learns from the arenas' own frames: judge_train's episodes (no world model was trained on them) and
# the validation episodes replayed open loop through each of the headline's world models in turn, labelled with the
# twin's outcome; judge-eval scores it on the held-out episodes as rendered and as each model replays them.
JUDGE_RUN ?= $(RUNS)/judge
JUDGE_WMS ?= echoarena/models/twin-joint echoarena/models/twin-ee_pose echoarena/models/twin-ee_delta
JUDGE_FLAGS ?=
JUDGE_EXTRA_DATA ?=
twin-judge: judge-data
	test -f $(JUDGE_RUN)/config.json || $(ECHO) train-judge --data $(DATA)/twin_train $(DATA)/judge_train \
		$(JUDGE_EXTRA_DATA) --val-data $(DATA)/twin_heldout --vae echoarena/models/twin-codec \
		--world-model $(JUDGE_WMS) --replay-data $(DATA)/judge_train --out $(JUDGE_RUN) --steps 800 \
		$(JUDGE_FLAGS) --quiet
	$(ECHO) judge-eval --judge $(JUDGE_RUN) --data $(DATA)/judge_heldout --world-model $(JUDGE_WMS) --card > /dev/null

# The candidate that reads the twin's own frames best (BENCHMARKS.md, "The judge alone": keypoint pooling and the
# slow successes), not shipped: on the arena's generated frames it ranks worse than the shipped judge ("Candidate
# judges on the joint arena's own frames").
.PHONY: judge-data-slow twin-judge-kps
twin-judge-kps: judge-data-slow
	$(MAKE) twin-judge JUDGE_RUN=$(RUNS)/judge-kps JUDGE_EXTRA_DATA=$(DATA)/judge_train_slow \
		JUDGE_FLAGS="--pool keypoints"

ship-twin-judge:
	rm -rf echoarena/models/twin-judge
	cp -r $(JUDGE_RUN) echoarena/models/twin-judge

# The judge on the arena's own closed loop (EVALUATION.md, "What bounds it": on the headline's scenes the learned
# checkpoints' real closed-loop rates follow the twin, the judge's reading of those frames does not). Off-pool servo
# variants (`servo:KNOB=V` names, none of the headline's pool) act on the shipped joint model's frames while MuJoCo
# executes the same actions in lockstep and labels each episode (`echoarena judge-episodes`): training episodes
# from seed 910000, calibration episodes from 920000 (the headline's scenes are 100000+). Two halves, so
# `make -j2 judge-closed-loop-data` runs one per core; each resumes where it stopped.
JUDGE_CL_A := servo:noise=0.003 servo:bias=0.008 servo:bias=0.015,servo=off servo:bias=0.022,servo=off \
	servo:bias=0.035,servo=off servo:noise=0.012 servo:noise=0.03
JUDGE_CL_B := servo:confusion=0.3 servo:confusion=0.7,servo=off servo:slowness=1.1,noise=0.004 servo:slowness=1.35 \
	servo:noise=0.018,bias=0.018,servo=off servo:pixel_noise=4 servo:noise=0.04,bias=0.03,servo=off
JUDGE_CL_VAL_A := servo:noise=0.008 servo:bias=0.028,servo=off servo:confusion=0.4
JUDGE_CL_VAL_B := servo:slowness=1.25,noise=0.01 servo:noise=0.022,bias=0.01,servo=off servo:pixel_noise=2,bias=0.012
# JUDGE_CL_WM: the world model whose frames the policies act on (default: the shipped joint model); another model's
# episodes go to another JUDGE_CL_DATA folder, e.g. the cooled candidate's (README, "The cooled model on the
# headline"): make -j2 judge-closed-loop-data JUDGE_CL_WM=runs/wm-cool-2677-blend JUDGE_CL_DATA=data/cool
JUDGE_CL_WM ?=
JUDGE_CL_DATA ?= $(DATA)
JUDGE_CL_WM_FLAG = $(if $(JUDGE_CL_WM),--world-model $(JUDGE_CL_WM))
.PHONY: judge-closed-loop-data judge-cl-a judge-cl-b judge-closed-loop-headline judge-closed-loop-headline-servos jcl-servos-a jcl-servos-b
judge-closed-loop-data: judge-cl-a judge-cl-b
judge-cl-a: jcl-val-a
	OMP_NUM_THREADS=1 $(ECHO) judge-episodes --policies $(JUDGE_CL_A) --episodes 3 --seed 910000 \
		--out $(JUDGE_CL_DATA)/judge_cl_train_a $(JUDGE_CL_WM_FLAG) --quiet
judge-cl-b: jcl-val-b
	OMP_NUM_THREADS=1 $(ECHO) judge-episodes --policies $(JUDGE_CL_B) --episodes 3 --seed 910000 \
		--out $(JUDGE_CL_DATA)/judge_cl_train_b $(JUDGE_CL_WM_FLAG) --quiet
# the calibration halves alone (about 12 minutes each at one thread)
.PHONY: jcl-val-a jcl-val-b
jcl-val-a: $(STAMP)
	OMP_NUM_THREADS=1 $(ECHO) judge-episodes --policies $(JUDGE_CL_VAL_A) --episodes 2 --seed 920000 \
		--out $(JUDGE_CL_DATA)/judge_cl_val_a $(JUDGE_CL_WM_FLAG) --quiet
jcl-val-b: $(STAMP)
	OMP_NUM_THREADS=1 $(ECHO) judge-episodes --policies $(JUDGE_CL_VAL_B) --episodes 2 --seed 920000 \
		--out $(JUDGE_CL_DATA)/judge_cl_val_b $(JUDGE_CL_WM_FLAG) --quiet

# The judge as twin-judge's recipe with those closed-loop episodes added to its training and calibration data;
# JUDGE_CL_FLAGS adds train-judge flags: the judge that also reads each episode's commanded joints is
#   make twin-judge-closed-loop JUDGE_CL_RUN=runs/judge-cl-cmd JUDGE_CL_FLAGS="--command-steps 16"
# (the world models' replays are cached between the two: ~/.cache/echoarena/judge-replays). The keypoint judge that
# also learns the slow successes (make judge-data-slow) on them:
#   make twin-judge-closed-loop JUDGE_CL_RUN=runs/judge-cl-kps JUDGE_CL_FLAGS="--pool keypoints" \
#     JUDGE_CL_EXTRA_DATA=data/judge_train_slow
JUDGE_CL_RUN ?= $(RUNS)/judge-cl
JUDGE_CL_FLAGS ?=
JUDGE_CL_EXTRA_DATA ?=
.PHONY: twin-judge-closed-loop
twin-judge-closed-loop: judge-data judge-closed-loop-data
	test -f $(JUDGE_CL_RUN)/config.json || $(ECHO) train-judge --data $(DATA)/twin_train $(DATA)/judge_train \
		$(JUDGE_CL_DATA)/judge_cl_train_a $(JUDGE_CL_DATA)/judge_cl_train_b $(JUDGE_CL_EXTRA_DATA) \
		--val-data $(DATA)/twin_heldout $(JUDGE_CL_DATA)/judge_cl_val_a \
		$(JUDGE_CL_DATA)/judge_cl_val_b --vae echoarena/models/twin-codec --world-model $(JUDGE_WMS) \
		--replay-data $(DATA)/judge_train --out $(JUDGE_CL_RUN) --steps 800 $(JUDGE_CL_FLAGS) --quiet
	$(ECHO) judge-eval --judge $(JUDGE_CL_RUN) --data $(DATA)/judge_heldout --world-model $(JUDGE_WMS) --card > /dev/null

# The candidate judge kept in git beside the shipped one (the shipped judge is what the headline's rows were judged
# with; replacing it needs the headline's arenas run again): `judge = "echoarena/models/twin-judge-next"` in a
# leaderboard config uses it.
.PHONY: ship-twin-judge-next
ship-twin-judge-next:
	rm -rf echoarena/models/twin-judge-next
	cp -r $(JUDGE_CL_RUN) echoarena/models/twin-judge-next

# The judge ensemble (`echoarena judge-ensemble`): the shipped judge and the closed-loop candidate, their stage
# probabilities mixed with the weights whose p(success) has the lowest Brier score on the calibration episodes
# (off-pool servo variants, seeds 920000+; `make -j2 jcl-val-a jcl-val-b` writes them), its threshold from the same:
# the lowest that reaches 95% accuracy there, capped so that it decides at least 90% of them (JUDGE_ENS_FLAGS; the
# headline's target is ≤ 10% undecided, and a judge that abstains on most episodes reads each rate from a biased few),
# then scored on the held-out judge episodes and the three arenas' replays of them (its card, as a trained judge's).
# A folder of JSON and a card beside its members; `judge = "echoarena/models/twin-judge-ens"` in a leaderboard uses it.
JUDGE_ENS ?= echoarena/models/twin-judge-ens
JUDGE_ENS_FLAGS ?= --min-coverage 0.9
.PHONY: twin-judge-ensemble
twin-judge-ensemble: jcl-val-a jcl-val-b
	$(ECHO) judge-ensemble --judges echoarena/models/twin-judge echoarena/models/twin-judge-next \
		--calibration-data $(JUDGE_CL_DATA)/judge_cl_val_a $(JUDGE_CL_DATA)/judge_cl_val_b --out $(JUDGE_ENS) \
		$(JUDGE_ENS_FLAGS)
	$(ECHO) judge-eval --judge $(JUDGE_ENS) --data $(DATA)/judge_heldout --world-model $(JUDGE_WMS) --card > /dev/null

# The headline's learned checkpoints on the headline's own scenes (seeds 100000+, 12 per task), closed loop with
# MuJoCo in lockstep: the test set on which `benchmarks.judge_closed_loop` compares judges (never trained on).
HEADLINE_LEARNED := act-6000 act-8000 act-cool-1000 act-cool-4000 dpt-8000 dpt-cool-4000
judge-closed-loop-headline: $(STAMP)
	$(ECHO) judge-episodes --policies $(HEADLINE_LEARNED) --episodes 12 --seed 100000 \
		--out $(DATA)/judge_cl_headline --quiet
# ... and the headline's nine scripted servos on the same scenes, in two halves (`make -j2`, one thread each), so that
# the benchmark ranks the whole pool: python -m benchmarks.judge_closed_loop --data data/judge_cl_headline
# data/judge_cl_headline_servos data/judge_cl_headline_servos_b
judge-closed-loop-headline-servos: jcl-servos-a jcl-servos-b
jcl-servos-a: $(STAMP)
	OMP_NUM_THREADS=1 $(ECHO) judge-episodes --policies servo-expert servo-steady servo-noservo servo-biased \
		servo-slow --episodes 12 --seed 100000 --out $(DATA)/judge_cl_headline_servos --quiet
jcl-servos-b: $(STAMP)
	OMP_NUM_THREADS=1 $(ECHO) judge-episodes --policies servo-shaky servo-confused servo-clumsy servo-lost \
		--episodes 12 --seed 100000 --out $(DATA)/judge_cl_headline_servos_b --quiet

# Learned reference policies: a compact ACT, then DP-T (the transformer-denoiser DP over the observation tokens) with
# its vision CNN started from that ACT run's DPT_VISION checkpoint (`--vision-init`: from scratch, DP never learned
# to look at the cube here; BENCHMARKS.md, "Does a policy look?"), both by behaviour cloning on successful twin
# episodes (twin_train's 25 per task plus policy_train's 100 per task: 25 demos per task left ACT 2x worse on held-out
# scenes than on its own), a checkpoint at each budget (the BUDGETS, plus the final step) so that one run gives
# policies of several skill levels. Their learning rate is constant (a run resumed with more --steps is the longer
# run); then each is cooled down, a second stage from one of its checkpoints (`--init`) whose learning rate falls
# from 1e-4 to 0 on a cosine over COOL_STEPS (ACT-14000: 0.46 in the screen; cooled 4000 steps: 0.71). One stage after
# the other (DP-T needs ACT's encoder), one thread each, each skipped once its last checkpoint exists, each resumable
# (ACT: ~4.3 min per 1000 steps at 64², DP-T ~11).
POLICY_STEPS ?= 16000
POLICY_BUDGETS ?= 1000,2000,4000,6000,8000,10000,12000,14000
DPT_VISION ?= 8000
DPT_STEPS ?= 8000
DPT_BUDGETS ?= 1000,2000,4000,6000
ACT_COOL_FROM ?= 14000
COOL_STEPS ?= 4000
COOL_BUDGETS ?= 1000,2000,3000
POLICY_DATA := --data $(DATA)/twin_train $(DATA)/policy_train
policy-data: $(STAMP)
	$(ECHO) twin generate --task all --episodes 100 --success-ratio 1.0 --seed 300000 --out $(DATA)/policy_train --quiet

# On a machine without runs/, a shipped checkpoint (echoarena/models/policies/NAME, the same fp16 weights as its run's
# folder) stands in for the run folder: a stage whose product is shipped is skipped, and the next stage starts from
# the shipped copy (DP-T's vision from act-8000, its cool-down from dpt-8000).
SHIPPED_POLICIES := echoarena/models/policies
twin-policies: twin-data policy-data
	@have() { test -f $(RUNS)/policy-$$1/step-$$2/policy.json || test -f $(SHIPPED_POLICIES)/$$1-$$2/policy.json; }; \
	from() { if test -f $(RUNS)/policy-$$1/step-$$2/policy.json; then echo $(RUNS)/policy-$$1/step-$$2; \
		else echo $(SHIPPED_POLICIES)/$$1-$$2; fi; }; \
	run() { echo "$$*"; OMP_NUM_THREADS=1 "$$@" || exit 1; }; \
	PD="--data $(DATA)/twin_train $(DATA)/policy_train"; \
	{ have act $(POLICY_STEPS) || { have act $(DPT_VISION) && { have dpt $(DPT_STEPS) || have dpt-cool $(COOL_STEPS); } \
		&& have act-cool $(COOL_STEPS); }; } || run $(ECHO) train-policy --family act $$PD --out $(RUNS)/policy-act \
		--steps $(POLICY_STEPS) --save-at $(POLICY_BUDGETS) --quiet; \
	have dpt $(DPT_STEPS) || have dpt-cool $(COOL_STEPS) || run $(ECHO) train-policy --family dp --backbone transformer \
		--vision-init $$(from act $(DPT_VISION)) $$PD --out $(RUNS)/policy-dpt --steps $(DPT_STEPS) \
		--save-at $(DPT_BUDGETS) --quiet; \
	have dpt-cool $(COOL_STEPS) || run $(ECHO) train-policy --family dp --backbone transformer \
		--init $$(from dpt $(DPT_STEPS)) --lr 1e-4 --lr-schedule cosine $$PD --out $(RUNS)/policy-dpt-cool \
		--steps $(COOL_STEPS) --save-at $(COOL_BUDGETS) --quiet; \
	have act-cool $(COOL_STEPS) || run $(ECHO) train-policy --family act --init $$(from act $(ACT_COOL_FROM)) --lr 1e-4 \
		--lr-schedule cosine $$PD --out $(RUNS)/policy-act-cool --steps $(COOL_STEPS) --save-at $(COOL_BUDGETS) --quiet

# Copy the checkpoints the headline ranks into the package (RUN-STEP: runs/policy-act/step-2000 → act-2000,
# runs/policy-act-cool/step-1000 → act-cool-1000), in place of the earlier ones; the others stay in runs/. The default
# is the pool the screen chose (BENCHMARKS.md, "Learned checkpoints on the re-framed twin": twin success from 0.06 to
# 0.71 there, both families, spread apart).
POLICY_SHIP ?= act-6000 act-8000 act-cool-1000 act-cool-4000 dpt-8000 dpt-cool-4000
ship-twin-policies:
	for p in $(POLICY_SHIP); do test -f $(RUNS)/policy-$${p%-*}/step-$${p##*-}/policy.json || \
		{ echo "POLICY_SHIP: no checkpoint $(RUNS)/policy-$${p%-*}/step-$${p##*-} (make twin-policies)"; exit 1; }; done
	mkdir -p echoarena/models/policies
	rm -rf echoarena/models/policies/*/
	for p in $(POLICY_SHIP); do cp -r $(RUNS)/policy-$${p%-*}/step-$${p##*-} echoarena/models/policies/$$p || exit 1; done

# The headline experiment (EVALUATION.md): twin ground truth + the joint, ee_pose and ee_delta arenas; resumable.
# The two baselines are shipped beside the joint model (echoarena/models/twin-ee_pose, twin-ee_delta), trained from its
# pre-training on its codec so all three arenas see the same latents (`make twin-baselines ship-twin-baselines`).
# It runs for hours (about 7 on 2 cores): HEADLINE_MINUTES=N stops it cleanly after N minutes (exit status 75, no
# report), and `make headline-carry` keeps what it has done in git (its episode rows and the ids of the weights that
# made them; no MCAP files) under HEADLINE_CARRY, which a machine without runs/headline starts from: the same command
# goes on with what is missing there (the run refuses rows made by other weights or settings). A complete run's
# results.json is carried too (the leaderboard writes it once, at the end, with that leg's episode count and wall
# time), so `make evaluation` works from the carry without a leaderboard call that would restamp it. A model shipped
# over one the rows were made with (`make ship-twin-joint`) runs only what it made again (`--rerun-changed`: the
# joint arena's episodes, set aside in runs/headline/superseded/; the ground truth and the other arenas stay).
HEADLINE_CARRY := benchmarks/results/headline-carry
HEADLINE_FILES := episodes.jsonl config.json model_ids.json
# On a machine without runs/headline, the carried rows (if any) become it: what headline, headline-next and
# headline-again start from.
HEADLINE_RESTORE = test -f $(RUNS)/headline/episodes.jsonl || ! test -f $(HEADLINE_CARRY)/episodes.jsonl || { \
	mkdir -p $(RUNS)/headline && for f in $(HEADLINE_FILES); do cp $(HEADLINE_CARRY)/$$f $(RUNS)/headline/ || exit 1; done; \
	! test -f $(HEADLINE_CARRY)/results.json || cp $(HEADLINE_CARRY)/results.json $(RUNS)/headline/; }
headline: $(STAMP)
	for i in ee_pose ee_delta; do $(PY) -c "import json; a, b = (json.load(open(f'echoarena/models/twin-{i}/echoarena.json'))\
		['image_size'] for i in ('joint', '$$i')); raise SystemExit(a != b)" 2>/dev/null || { echo "echoarena/models/\
		twin-$$i is missing or made for other frames than twin-joint's: make twin-baselines ship-twin-baselines"; \
		exit 1; }; done
	$(HEADLINE_RESTORE)
	$(ECHO) leaderboard --config echoarena/configs/leaderboard-headline.toml --out $(RUNS)/headline --quiet \
		--rerun-changed $(if $(HEADLINE_MINUTES),--max-minutes $(HEADLINE_MINUTES))
	$(MAKE) evaluation

# The headline's arenas with the wrist warp from each episode's first observation (reproject_from = "first"), against
# the headline's own twin episodes (--twin-from: they depend on no world-model setting): ~30 min on 2 cores.
headline-first: $(STAMP)
	test -f $(RUNS)/headline/config.json
	$(ECHO) leaderboard --config echoarena/configs/leaderboard-headline-first.toml --out $(RUNS)/headline-first \
		--twin-from $(RUNS)/headline --quiet

# The headline's `joint` arena with the candidate default model (twin-joint-next) against the headline's own twin
# episodes (--twin-from; carried rows on a new machine), the same judge: what keeping the objects does to the ranking
# before the candidate ships (29 min on 2 cores, float32; resumable, HEADLINE_MINUTES as for headline).
headline-next: $(STAMP)
	$(HEADLINE_RESTORE)
	$(ECHO) leaderboard --config echoarena/configs/leaderboard-headline-next.toml --out $(RUNS)/headline-next \
		--twin-from $(RUNS)/headline --quiet $(if $(HEADLINE_MINUTES),--max-minutes $(HEADLINE_MINUTES))

# The headline again after its world models (or judge) were made anew: runs/headline's rows moved to
# runs/headline-prev, a fresh runs/headline started with their twin episodes (--twin-from: they depend on no world
# model), then the arenas and EVALUATION.md as `make headline` runs them (which resumes it after a stop).
headline-joint: $(STAMP)
	$(HEADLINE_RESTORE)
	$(ECHO) leaderboard --config echoarena/configs/leaderboard-headline-joint.toml --out $(RUNS)/headline-joint \
		--twin-from $(RUNS)/headline --quiet $(if $(HEADLINE_MINUTES),--max-minutes $(HEADLINE_MINUTES))

headline-again: $(STAMP)
	$(HEADLINE_RESTORE)
	rm -rf $(RUNS)/headline-prev && mv $(RUNS)/headline $(RUNS)/headline-prev
	$(ECHO) leaderboard --config echoarena/configs/leaderboard-headline.toml --out $(RUNS)/headline \
		--twin-from $(RUNS)/headline-prev --quiet $(if $(HEADLINE_MINUTES),--max-minutes $(HEADLINE_MINUTES))
	$(MAKE) evaluation

headline-carry:
	test -f $(RUNS)/headline/episodes.jsonl
	mkdir -p $(HEADLINE_CARRY)
	for f in $(HEADLINE_FILES); do cp $(RUNS)/headline/$$f $(HEADLINE_CARRY)/ || exit 1; done
	rm -f $(HEADLINE_CARRY)/results.json && ! test -f $(RUNS)/headline/results.json || \
		cp $(RUNS)/headline/results.json $(HEADLINE_CARRY)/

# EVALUATION.md from the headline run: the headline's judge scored again on the held-out judge episodes as rendered and
# as each of the three arenas replays them (its agreement, in the report), then the report and its frame strips. A
# headline carried here as its rows (no MCAP files) has its twin episodes' frames from one scene per policy and task
# recorded again (leaderboard-headline-twin-mcap.toml, a few minutes; used where the outcome is the carried row's).
# The headline's judge (leaderboard-headline.toml).
JUDGE ?= echoarena/models/twin-judge-ens
evaluation: $(STAMP)
	$(HEADLINE_RESTORE)
	$(ECHO) twin generate --task all --episodes 25 --seed 800000 --out $(DATA)/judge_heldout --quiet
	$(ECHO) judge-eval --judge $(JUDGE) --data $(DATA)/judge_heldout --world-model $(JUDGE_WMS) --card > /dev/null
	$(ECHO) leaderboard --config echoarena/configs/leaderboard-headline-twin-mcap.toml --out $(RUNS)/headline-twin-mcap \
		--quiet > /dev/null
	$(ECHO) evaluation --run $(RUNS)/headline --out EVALUATION.md --mcap-from $(RUNS)/headline-twin-mcap

# The evidence EVALUATION.md's "what bounds it" reads, measured again on the headline's models (each record names the
# weights it ran; a record on other weights is shown as such and not read): the codec alone and the twin's own
# actions replayed, the policy on the arena's frames with MuJoCo deciding (view_swap: both views generated, judged;
# then each view alone), for the headline's learned checkpoints and scenes (~85 min on 2 cores in all, float32). A
# headline carried here as its rows has its 720 twin scenes recorded again first (leaderboard-headline-twin-mcap-all
# .toml, ~12 min), since the replay reads their commands from the MCAP files; then `make evaluation`.
.PHONY: evidence
evidence: $(STAMP)
	$(HEADLINE_RESTORE)
	$(ECHO) leaderboard --config echoarena/configs/leaderboard-headline-twin-mcap-all.toml \
		--out $(RUNS)/headline-twin-mcap-all --quiet > /dev/null
	$(PY) -m benchmarks.codec_twin --rows $(RUNS)/headline/episodes.jsonl --policies $(HEADLINE_LEARNED) \
		--json benchmarks/results/codec-twin-learned.json
	$(PY) -m benchmarks.replay_split --run $(RUNS)/headline --mcap-from $(RUNS)/headline-twin-mcap-all \
		--json benchmarks/results/replay-split.json
	$(PY) -m benchmarks.view_swap --policies $(HEADLINE_LEARNED) --conditions both \
		--json benchmarks/results/view-swap-judged.json
	$(PY) -m benchmarks.view_swap --policies $(HEADLINE_LEARNED) --conditions both side wrist \
		--json benchmarks/results/view-swap.json
