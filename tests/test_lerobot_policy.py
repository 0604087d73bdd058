"""LeRobot checkpoints behind the Policy protocol (policies/lerobot_policy.py), with LeRobot's own classes, offline.

Tiny ACT and Diffusion Policy checkpoints are built from LeRobot's configs with random weights (resnet18 backbones
without ImageNet weights, so nothing is downloaded), their normalisation set up the LeRobot 0.4 way (dataset stats in
the pre/post-processor pipelines saved next to the model), written with ``save_pretrained`` and loaded back through
``LeRobotPolicy`` — then run on the real twin.

Only ACT and Diffusion run. A π0/π0.5 checkpoint is PaliGemma-sized (about 3 B parameters: gigabytes of weights that
this machine must not download, and more memory than a CPU test should take), and LeRobot 0.4.4's PI0Policy also needs
LeRobot's transformers fork (a git branch, not on PyPI) and the PaliGemma tokenizer from the hub. For π0/π0.5 the test
checks what needs no weights: a config written by LeRobot's PI0Config/PI05Config maps to the right family and spec
(the instruction goes to LeRobot as ``task``, checked on ACT's batch below).

Runs where the optional extra is installed (``scripts/install-lerobot.sh``); skipped elsewhere.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("lerobot")

from echoarena import robots  # noqa: E402
from echoarena.arena import START_JOINTS, EpisodeSpec, TwinEnvironment, run_episodes  # noqa: E402
from policies.base import Policy, PolicyError, PolicyObservation  # noqa: E402
from policies.lerobot_policy import LeRobotPolicy, import_lerobot, read_checkpoint  # noqa: E402

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
LO, HI = robots.get("panda").action_bounds()
INSTRUCTION = "push the blue cube onto the orange target"


def _features(cameras=("side", "wrist"), size=96, action_dim=8):
    from lerobot.configs.types import FeatureType, PolicyFeature

    inputs = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, size, size)) for c in cameras}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (8,))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (action_dim,))}


def _stats(inputs, outputs):
    """Dataset statistics as a LeRobot dataset would give them: actions near the start pose, inside the limits."""
    import torch

    def t(x):
        return torch.as_tensor(np.asarray(x, np.float32))

    center = START_JOINTS.copy()
    center[7] = 0.5  # the gripper starts fully open (1.0), at its limit
    stats = {}
    for key, ft in {**inputs, **outputs}.items():
        if ft.type.value == "VISUAL":
            stats[key] = {"mean": t(np.full((3, 1, 1), 0.5)), "std": t(np.full((3, 1, 1), 0.25))}
            stats[key] |= {"min": t(np.zeros((3, 1, 1))), "max": t(np.ones((3, 1, 1)))}
        else:
            n, std = ft.shape[0], 0.01 if ft.type.value == "ACTION" else 0.5
            stats[key] = {"mean": t(center[:n]), "std": t(np.full(n, std)), "min": t(LO[:n]), "max": t(HI[:n])}
    return stats


def _save(cfg, folder: Path) -> Path:
    """A checkpoint folder the way LeRobot 0.4 writes one: policy + pre/post-processors with the dataset stats."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    policy = get_policy_class(cfg.type)(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=_stats(cfg.input_features, cfg.output_features))
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return folder


def _act_config(cameras=("side", "wrist"), action_dim=8, chunk_size=20):
    from lerobot.policies.act.configuration_act import ACTConfig

    inputs, outputs = _features(cameras, action_dim=action_dim)
    return ACTConfig(
        input_features=inputs,
        output_features=outputs,
        chunk_size=chunk_size,
        n_action_steps=chunk_size,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
        pretrained_backbone_weights=None,
        device="cpu",
    )


def _dp_config():
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    inputs, outputs = _features()
    return DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,  # LeRobot's default execution length; the adapter raises it to the arena's 15
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        diffusion_step_embed_dim=16,
        spatial_softmax_num_keypoints=8,
        num_train_timesteps=10,
        num_inference_steps=3,
        device="cpu",
    )


@pytest.fixture(scope="module", autouse=True)
def _lerobot():
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import_lerobot()


@pytest.fixture(scope="module")
def act_ckpt(tmp_path_factory) -> Path:
    return _save(_act_config(), tmp_path_factory.mktemp("act"))


@pytest.fixture(scope="module")
def dp_ckpt(tmp_path_factory) -> Path:
    return _save(_dp_config(), tmp_path_factory.mktemp("dp"))


def _obs(pol: LeRobotPolicy, size: int | None = None, seed: int = 0) -> PolicyObservation:
    rng = np.random.default_rng(seed)
    H, W = (size, size) if size else pol.spec.image_size
    frames = {v: rng.integers(0, 256, (pol.spec.frames, H, W, 3), dtype=np.uint8) for v in pol.spec.views}
    return PolicyObservation(frames, START_JOINTS.copy(), INSTRUCTION, 0, {v: True for v in frames})


def _check_chunk(a: np.ndarray) -> None:
    assert isinstance(a, np.ndarray) and a.dtype == np.float64
    assert a.shape == (15, 8)
    assert np.isfinite(a).all()


# -- the lazy import ------------------------------------------------------------------------------------------------
def _python(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


def test_importing_the_adapter_does_not_import_lerobot():
    r = _python(
        "import sys, policies, policies.lerobot_policy\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('lerobot', 'torchvision')))"
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_the_extra_leaves_the_rest_of_the_project_importable():
    # diffusers imports any torchvision it finds; the install keeps LeRobot's CUDA-built one out of its sight
    r = _python("import diffusers.training_utils, echoarena.wm.train, policies.learned")
    assert r.returncode == 0, r.stderr


def test_without_lerobot_construction_says_how_to_install(act_ckpt):
    # a Python where `import lerobot` fails (sys.modules[name] = None is how Python marks a module as unimportable)
    r = _python(
        "import sys\nsys.modules['lerobot'] = None\n"
        "from policies.lerobot_policy import LeRobotPolicy\n"
        f"try:\n    LeRobotPolicy({str(act_ckpt)!r})\nexcept ImportError as e:\n    print('ImportError:', e)\n"
    )
    assert r.returncode == 0, r.stderr
    assert "ImportError: LeRobot is not installed" in r.stdout
    assert "scripts/install-lerobot.sh" in r.stdout and "--no-deps lerobot==" in r.stdout


# -- ACT and Diffusion ----------------------------------------------------------------------------------------------
def test_act_checkpoint_spec_and_chunk(act_ckpt):
    pol = LeRobotPolicy(act_ckpt)
    assert isinstance(pol, Policy)
    s = pol.spec
    assert (s.family, s.horizon, s.frames, s.views, s.image_size) == ("act", 15, 1, ("side", "wrist"), (96, 96))
    pol.reset(INSTRUCTION)
    a = pol.infer(_obs(pol))
    _check_chunk(a)
    assert np.array_equal(a, pol.infer(_obs(pol)))  # ACT at inference is deterministic (z = 0, no dropout)
    # frames of another size are resized to the checkpoint's declared 3 x 96 x 96
    _check_chunk(pol.infer(_obs(pol, size=64)))
    # the instruction reaches LeRobot as the batch's task (what π0/π0.5's tokenizer step reads)
    batch = pol._batch(_obs(pol), 0, START_JOINTS.astype(np.float32))
    assert batch["task"] == [INSTRUCTION]
    assert tuple(batch["observation.images.side"].shape) == (1, 3, 96, 96)


def test_diffusion_checkpoint_spec_and_chunk(dp_ckpt):
    pol = LeRobotPolicy(dp_ckpt)
    s = pol.spec
    assert (s.family, s.horizon, s.frames, s.views, s.image_size) == ("dp", 15, 2, ("side", "wrist"), (96, 96))
    assert pol.config.n_action_steps == 15
    obs = _obs(pol)
    pol.reset(INSTRUCTION)
    a = pol.infer(obs)
    _check_chunk(a)
    assert (a >= LO - 1e-6).all() and (a <= HI + 1e-6).all()  # clip_sample + MIN_MAX: inside the stats' range
    pol.reset(INSTRUCTION)
    assert np.array_equal(a, pol.infer(obs))  # the episode seed fixes the sampling noise
    pol.seed = 1
    pol.reset(INSTRUCTION)
    assert not np.array_equal(a, pol.infer(obs))


@pytest.mark.parametrize("which", ["act", "dp"])
def test_closed_loop_on_the_twin(which, act_ckpt, dp_ckpt):
    policy = LeRobotPolicy(act_ckpt if which == "act" else dp_ckpt)
    rec = run_episodes(TwinEnvironment(), [EpisodeSpec("push_blue_target", 0, f"lerobot-{which}")], lambda s: policy)[0]
    # an untrained policy may command joints outside their limits: the arena then records that as the failure
    assert rec.failure is None or "outside its limits" in rec.failure, rec.failure
    assert rec.chunks or "outside its limits" in rec.failure
    if rec.failure is None:
        assert rec.steps == 60 and rec.chunks[0] == 15
        assert rec.outcome is not None


# -- bad checkpoints ------------------------------------------------------------------------------------------------
def test_folder_without_config_json(tmp_path, act_ckpt):
    shutil.copy(act_ckpt / "model.safetensors", tmp_path / "model.safetensors")
    with pytest.raises(FileNotFoundError, match="no config.json"):
        LeRobotPolicy(tmp_path)


def test_checkpoint_without_its_normalisation_files(tmp_path, act_ckpt):
    for f in ("config.json", "model.safetensors"):  # what save_pretrained alone writes: no dataset stats
        shutil.copy(act_ckpt / f, tmp_path / f)
    with pytest.raises(FileNotFoundError, match=r"no policy_preprocessor.json / policy_postprocessor.json"):
        LeRobotPolicy(tmp_path)


def test_unsupported_policy_type(tmp_path):
    from lerobot.policies.tdmpc.configuration_tdmpc import TDMPCConfig

    inputs, outputs = _features(size=64)
    TDMPCConfig(input_features=inputs, output_features=outputs, device="cpu")._save_pretrained(tmp_path)
    with pytest.raises(ValueError, match=r"type 'tdmpc' is not supported; supported types: act, diffusion, pi0, pi05"):
        LeRobotPolicy(tmp_path)


def test_camera_mismatch_and_camera_map(tmp_path):
    folder = _save(_act_config(cameras=("top", "wrist")), tmp_path)
    with pytest.raises(PolicyError) as e:
        LeRobotPolicy(folder)
    msg = str(e.value)
    assert "camera(s) ['top'] have no EchoArena view" in msg
    assert "['top', 'wrist']" in msg and "['side', 'wrist']" in msg and "camera_map" in msg
    with pytest.raises(PolicyError, match=r"\['front'\] are not EchoArena panda views"):
        LeRobotPolicy(folder, camera_map={"front": "top"})
    with pytest.raises(PolicyError, match=r"\['head'\] are not checkpoint cameras"):
        LeRobotPolicy(folder, camera_map={"side": "head"})
    pol = LeRobotPolicy(folder, camera_map={"side": "top"})
    assert pol.spec.views == ("side", "wrist")
    assert pol.cameras == {"observation.images.top": "side", "observation.images.wrist": "wrist"}
    pol.reset(INSTRUCTION)
    _check_chunk(pol.infer(_obs(pol)))


def test_action_size_mismatch(tmp_path):
    folder = _save(_act_config(action_dim=7), tmp_path)
    with pytest.raises(PolicyError, match=r"action has 7 values; the panda takes 8 joint targets"):
        LeRobotPolicy(folder)


def test_chunk_shorter_than_the_horizon(tmp_path):
    _act_config(chunk_size=10)._save_pretrained(tmp_path)
    with pytest.raises(PolicyError, match=r"predicts 10 actions per call \(chunk_size 10\).*horizon is 15"):
        LeRobotPolicy(tmp_path)
    assert read_checkpoint(tmp_path, horizon=10).spec.horizon == 10


@pytest.mark.parametrize("kind", ["pi0", "pi05"])
def test_pi0_configs_map_to_their_family(kind, tmp_path):
    """Config level only: π0/π0.5 weights are PaliGemma-sized (see the module docstring)."""
    if kind == "pi0":
        from lerobot.policies.pi0.configuration_pi0 import PI0Config as Config
    else:
        from lerobot.policies.pi05.configuration_pi05 import PI05Config as Config
    inputs, outputs = _features(size=224)
    Config(input_features=inputs, output_features=outputs, device="cpu")._save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["type"] == kind
    ck = read_checkpoint(tmp_path)
    s = ck.spec
    assert (s.family, s.horizon, s.frames, s.views, s.image_size) == (kind, 15, 1, ("side", "wrist"), (224, 224))
    assert ck.rows == 50 and ck.state_dim == 8 and ck.action_dim == 8
