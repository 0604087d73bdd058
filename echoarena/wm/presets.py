"""Training presets: the three settings of the paper's Table 1 (IRASim-XL/2 backbone) and a CPU-sized twin preset.

Only the observation layout and the embodiment change between settings — and a run takes its views, their image
size and its action layout from its data and robot, not from here (``num_views``, ``image_size`` and
``action_dim`` describe the paper's setting); the backbone and the recipe (16-frame clips,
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
    num_views: int  # the setting's views: descriptive, a run's views are its training data's
    image_size: tuple[int, int]  # per view (height, width), likewise descriptive: the data's size is the model's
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
    # The recipe's levers; what each was measured to do is in README.md ("The recipe, arm by arm" for the re-framed
    # twin, "Seven ways to keep the cubes in view" for the first one), with the commands that measured it.
    # ``prediction_type`` "sample" is x-prediction (JiT; with ``residual`` the clean difference from the last
    # conditioning latent).
    context_frames: int = 1  # clean frames that condition a round (IRASim: 1; DIAMOND stacks 4, the first repeated)
    ee_maps: bool = False  # the commanded tool-centre point drawn into each calibrated view (EnerVerse-AC)
    # The conditioning latent warped into each frame's camera pose for the cameras on the arm (wrist), through the
    # table plane (``echoarena.wm.reprojection``): where a table object lands in a moving view is geometry.
    reproject: bool = False
    # Robot maps: the robot drawn at every frame's commanded joints into each calibrated or mounted view
    # (``echoarena.wm.robot_maps``), so the arm's look is read off a render rather than learned from joints.
    robot_maps: bool = False
    # Every frame's action features followed by the chunk start's (the joints last commanded): absolute actions alone
    # do not say where the arm is, so "hold still" is not something the model can read off them.
    state_conditioning: bool = False
    # Fraction of each training batch made of held-still clips (a rest frame repeated, its start commanded
    # throughout): what ``fidelity --still`` probes, taught from frames where the recorded arm was at rest.
    still_clips: float = 0.0
    # Extra loss weight on latent cells that hold a task object (in the target or the conditioning frame, so both
    # where an object goes and where it was count); 0 is the paper's plain MSE.
    object_weight: float = 0.0
    # Largest std of the Gaussian noise added to the conditioning latent in training, the DiT told the level
    # (GameNGen's remedy for autoregressive drift); 0: the paper's clean conditioning frame.
    cond_noise: float = 0.0
    # Most closed-loop rounds the model generates itself, in training, before a clip's conditioning frame (the
    # pushforward trick; 0: the true frame, IRASim's). ``model`` may set ``anchor_condition`` (the episode's first
    # latent beside every frame), which gives such a model something to repair a faded object from, and
    # ``concat_condition`` (the clean conditioning latent concatenated to every frame's channels, as SVD does);
    # ``patch_size`` sets how many latent cells a DiT token spans.
    pushforward: int = 0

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
