"""Training presets: the three settings of the paper's Table 1 (IRASim-XL/2 backbone) and a CPU-sized twin preset.

Only the observation layout and the embodiment change between settings; the backbone and the recipe (16-frame clips,
one masked conditioning frame, frame-level conditioning, joint actions, DDPM with 1000 linear-beta steps and epsilon
prediction, AdamW, gradient clipping 0.1, seed 3407) are shared. The twin preset keeps the recipe's structure but
shrinks the backbone and changes what is needed to learn anything in about two hours of a 2-core CPU (a few thousand
steps): higher learning rates with a batch of 8, v-prediction instead of epsilon (an epsilon model early in training
turns its noise error into x0 garbage at high noise levels: the first twin run, 1200 steps, scored below the
repeat-the-first-frame baseline), and *residual* frames — the DiT diffuses each frame's difference from the clean
conditioning latent, so the static scene is given and the budget goes into what moves.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

__all__ = ["PRESETS", "Preset", "get_preset", "IRASIM_XL2"]

IRASIM_XL2 = {"hidden_size": 1152, "depth": 28, "num_heads": 16, "patch_size": 2}


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    num_views: int
    image_size: tuple[int, int]  # per view (height, width)
    action_dim: int  # joint-space action size of the setting's embodiment (grippers included)
    embodiment: str | None  # registry name, or None when the user must name theirs
    model: dict = field(default_factory=dict)  # ActionDiT kwargs beyond the data layout
    lr_pretrain: float | None = 1e-4  # None: this setting has no task-agnostic pre-training (Franka-Real)
    lr_finetune: float = 2.5e-5
    steps_pretrain: int = 200_000
    steps_finetune: int = 150_000
    batch_size: int = 2
    ema_decay: float = 0.9999
    grad_clip: float = 0.1
    num_frames: int = 16
    seed: int = 3407
    vae_downsample: int = 8
    prediction_type: str = "epsilon"  # IRASim's; "v_prediction" keeps early x0 estimates sane on a short budget
    residual: bool = False  # diffuse frames as differences from the conditioning latent (what moves, not the scene)
    # The levers of the re-framed twin's recipe A/B (`bash scripts/recipe-ab.sh`; its table, written by `python -m
    # benchmarks.recipe_ab --write README.md`, is README's "The recipe, arm by arm" — the numbers live there, not
    # here): ``prediction_type`` "sample" is x-prediction (JiT; with ``residual`` the clean difference from the last
    # conditioning latent); ``context_frames`` K > 1 conditions each round on the last K latents (DIAMOND stacks 4,
    # GameNGen gains 1 dB from 1 → 2), the first repeated at an episode's start; ``ee_maps`` draws the commanded
    # tool-centre point into each calibrated view as a per-frame DiT input (EnerVerse-AC, ``echoarena.wm.ee_maps``).
    context_frames: int = 1  # clean frames that condition a round (IRASim: 1; DIAMOND stacks 4)
    ee_maps: bool = False  # end-effector maps in the calibrated views as a per-frame input (EnerVerse-AC)
    # Extra loss weight on latent cells that hold a task object (in the target frame or the conditioning frame, so
    # both where an object goes and where it was count). 0 is the paper's plain MSE, and the twin preset's too: an
    # A/B of the twin pre-training stage (1200 steps each, 6 held-out episodes) with weight 10 raised object IoU only
    # from 0.33 to 0.36 (step 15) and 0.18 to 0.21 (3-round rollout) but cost 2.2 dB of PSNR (17.7 → 15.5 at step
    # 15, below the repeat-frame baseline's 15.3) — objects cover 2.5% (side) to 7% (wrist) of the 12×12 cells, so
    # weight 10 hands the wrist view's loss half to them. (`echoarena train --stage pretrain --object-weight 10 …`,
    # then `echoarena fidelity --model RUN/model --data data/twin_heldout --episodes 6` for each run.)
    object_weight: float = 0.0
    # Largest std of the Gaussian noise added to the conditioning latent in training (GameNGen's remedy for
    # autoregressive drift; the DiT is told the level, see ``ActionDiT(cond_noise_conditioning=)``). 0: off, the
    # paper's clean conditioning frame, and the twin preset's: an A/B continuing the shipped joint model's
    # fine-tuning for 600 more steps each (`echoarena train --stage finetune --interface joint --data
    # data/twin_train --val-data data/twin_heldout --vae runs/vae-obj20 --init echoarena/models/twin-joint --steps 600
    # --out runs/ab/ft-more`, and the same with `--cond-noise 0.7 --out runs/ab/ft-cn07`; `echoarena fidelity --model
    # RUN/model --data data/twin_heldout --episodes 12 --still`) drifted *more* with it: with the arm held still,
    # object IoU at step 45 0.195 vs 0.392 (at inference level 0; 0.16 at level 0.1), rollout object IoU 0.226 vs
    # 0.237, validation loss 0.196 vs 0.190. The control run, 600 plain steps more, kept more objects than the shipped
    # model (rollout object IoU 0.237 vs 0.203): what it lacks is training, not this.
    cond_noise: float = 0.0
    # Most closed-loop rounds the model generates itself, in training, before a clip's conditioning frame (0: the true
    # frame, IRASim's; ``echoarena train --pushforward K``): the remedy for drift that trains on the model's own errors
    # rather than on Gaussian noise. ``model`` may set ``anchor_condition`` (the episode's first latent beside every
    # frame, ``--anchor``), which gives such a model something to repair a faded object from. Off in the twin preset:
    # 1000 more fine-tuning steps from the shipped joint model (`echoarena train --stage finetune --interface joint
    # --data data/twin_train --val-data data/twin_heldout --vae echoarena/models/twin-joint/vae --init
    # echoarena/models/twin-joint --pushforward 2 [--anchor] --steps 1000 --max-minutes 55 --out runs/ab/pf2[-anchor]`,
    # both at once with OMP_NUM_THREADS=1: 994 / 997 steps), fidelity as for --cond-noise (12 held-out episodes of
    # pick_place_red and stack_green_yellow, `--still`): object IoU step 15 / rollout / step 45 0.378 / 0.207 / 0.071
    # without the anchor, 0.382 / 0.211 / 0.072 with it, vs 0.349 / 0.199 / 0.021 after 1399 plain steps, but 0.336 /
    # 0.339 vs 0.407 at step 45 with the arm held still. Closed loop (the headline config limited to the shipped joint
    # model plus both runs as further world models, `echoarena leaderboard --out` a copy of the headline run so that
    # its twin and joint episodes are reused): Pearson 0.47 / 0.46 vs 0.49, Spearman 0.67 / 0.72 vs 0.53, MMRV 0.370 /
    # 0.335 vs 0.471 with overlapping intervals, and the objects still gone from the last side-view frame of 95% of
    # the episodes (shipped 97%). The anchor's patch weights grew to 4% of the frame's in 1000 steps: barely used.
    pushforward: int = 0
    # ``model`` may also set ActionDiT's ``concat_condition`` (the clean conditioning latent concatenated to every
    # frame's channels, as SVD does); the twin preset leaves it off. A/B on the twin pre-training stage (1200 steps
    # each, the same data, seed and validation clips; `echoarena train --stage pretrain --concat-condition …` →
    # runs/twin-joint-cc-pretrain, fidelity on 6 held-out episodes → runs/ab/pretrain-cc.json vs pretrain-ow0.json):
    # validation loss 0.246 vs 0.269 and PSNR step 15 / rollout / step 45 20.36 / 20.14 / 18.60 vs 17.66 / 18.14 /
    # 16.67 dB — the arm is drawn far better — but object IoU 0.20 / 0.13 / 0.00 vs 0.33 / 0.18 / 0.00: the cubes
    # fade sooner, and the objects are what a judge and a policy need.
    # ``patch_size`` (also `echoarena train --patch-size`): 1 gives every 12×12 latent cell its own token, so a cube
    # is no longer a corner of a 2×2 token. A/B on the pre-training stage at 400 steps each (`echoarena train --stage
    # pretrain --data data/twin_play --val-data data/twin_heldout --vae runs/vae-obj20 --steps 400 --patch-size P
    # --out runs/ab/pP-pretrain`, then `echoarena fidelity --model runs/ab/pP-pretrain/model --data
    # data/twin_heldout --episodes 6 --summary-only --out runs/ab/pretrain-pP-400.json`): patch 1 vs 2, validation
    # loss 0.3164 vs 0.3167, MSE on object cells 0.922 vs 0.908, PSNR step 15 / rollout 15.44 / 16.13 vs 15.43 /
    # 16.11 dB, object IoU 0.342 / 0.212 vs 0.345 / 0.214 — no difference, at 3.5× the time per training step (the
    # runs' log.jsonl time_s where each ran alone: patch 1 steps 350–390, 6.35 s/step; runs/twin-joint-pretrain
    # steps 1010–1190, 1.80 s/step). The token grid is not what loses the cubes.

    @property
    def latent_size(self) -> tuple[int, int]:
        return self.image_size[0] // self.vae_downsample, self.image_size[1] // self.vae_downsample

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "simpler",
            "Simpler-WidowX (BridgeV2): 1 view 256×320, single arm, 6 joints + gripper; IRASim-XL/2",
            num_views=1,
            image_size=(256, 320),
            action_dim=7,
            embodiment=None,
            model=dict(IRASIM_XL2),
        ),
        Preset(
            "robotwin",
            "RoboTwin (AgileX): 3 views 176×304, dual arm, 2 × (6 joints + gripper); IRASim-XL/2",
            num_views=3,
            image_size=(176, 304),
            action_dim=14,
            embodiment=None,
            model=dict(IRASIM_XL2),
        ),
        Preset(
            "franka_real",
            "Franka-Real: 2 views 240×320, Panda 7 joints + gripper, no task-agnostic pre-training; IRASim-XL/2",
            num_views=2,
            image_size=(240, 320),
            action_dim=8,
            embodiment="panda",
            model=dict(IRASIM_XL2),
            lr_pretrain=None,
        ),
        Preset(
            "twin",
            "MuJoCo twin (CPU-sized): 2 views 128×128, Panda 7 joints + gripper; depth 8, hidden 160 — "
            "lr 4e-4 / 2e-4, EMA 0.999, v-prediction and residual frames because the whole budget is a few "
            "thousand steps",
            num_views=2,
            image_size=(128, 128),
            action_dim=8,
            embodiment="panda",
            model={"hidden_size": 160, "depth": 8, "num_heads": 4, "patch_size": 2, "mlp_activation": "gelu"},
            lr_pretrain=4e-4,
            lr_finetune=2e-4,
            steps_pretrain=1200,
            steps_finetune=2300,
            batch_size=8,
            ema_decay=0.999,
            prediction_type="v_prediction",
            residual=True,
        ),
        Preset(
            "tiny",
            "Smoke tests only: 2 views 32×32, Panda; depth 2, hidden 32 — trains in seconds, predicts nothing useful",
            num_views=2,
            image_size=(32, 32),
            action_dim=8,
            embodiment="panda",
            model={"hidden_size": 32, "depth": 2, "num_heads": 2, "patch_size": 2},
            lr_pretrain=1e-3,
            lr_finetune=1e-3,
            steps_pretrain=4,
            steps_finetune=4,
            batch_size=2,
            ema_decay=0.99,
            prediction_type="v_prediction",
            residual=True,
        ),
    )
}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"--preset {name!r} is unknown; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
