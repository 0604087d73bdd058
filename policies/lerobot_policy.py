"""LeRobot pretrained policies (ACT, Diffusion Policy, π0, π0.5) from a local checkpoint folder, offline.

A checkpoint folder is what ``PreTrainedPolicy.save_pretrained`` writes — ``config.json`` + ``model.safetensors`` —
plus, from LeRobot 0.4 on, the processor pipelines that hold the normalisation statistics (``policy_preprocessor.json``,
``policy_postprocessor.json`` and their ``*.safetensors`` state files). ``LeRobotPolicy(folder)`` reads the config's
``type`` to pick the family (``act`` → act, ``diffusion`` → dp, ``pi0``, ``pi05``) and the spec (horizon per
:func:`policies.base.family_spec`, ``frames`` = the checkpoint's ``n_obs_steps``, views and image size from its image
features), and on each ``infer`` builds LeRobot's batch from the arena's observation:

- ``observation.images.<camera>``: float32 ``[1, 3, H, W]`` in [0, 1], resized to the feature's declared shape; each
  checkpoint camera is fed by the EchoArena view of the same name, or by the one ``camera_map`` names
  (``{echoarena_view: checkpoint_camera}``);
- ``observation.state``: the joint vector (7 Panda joints + gripper in [0, 1]);
- ``task``: the instruction (what π0/π0.5's tokenizer step reads; other policies ignore it);

runs it through the saved pre-processor, ``predict_action_chunk`` (LeRobot ≥ 0.3; older versions fall back to
``select_action`` calls) and the post-processor (un-normalisation), and returns the first ``spec.horizon`` rows.

Diffusion Policy with ``n_obs_steps`` > 1 gets the arena's frame history (``obs.frames``, consecutive control steps)
and the matching joint history: the arena's proprioception is the last commanded joint vector, so the states of the
previous steps are the last rows of the chunk this policy returned before (repeated at the start, as LeRobot's own
queues do).

LeRobot is an optional extra, imported only when a ``LeRobotPolicy`` is constructed (``scripts/install-lerobot.sh``
installs it; it cannot be a plain pip extra because LeRobot pins torch < 2.11). Its torchvision is kept out of
site-packages (``TORCHVISION_DIR``, put on ``sys.path`` here only; see ``_import_torchvision``). Nothing contacts a hub:
``HF_HUB_OFFLINE=1`` is set, only local paths are passed, and the config's ``pretrained_backbone_weights`` (torchvision
ImageNet weights that ACT would otherwise download while building the model) is cleared — the checkpoint's own
``model.safetensors`` overwrites the backbone anyway. π0/π0.5 additionally need LeRobot's transformers fork and the
PaliGemma tokenizer in the local Hugging Face cache; without them loading fails with LeRobot's own error.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echoarena import robots
from policies.base import PolicyError, PolicyObservation, PolicySpec, family_spec

__all__ = [
    "INSTALL_HINT",
    "LEROBOT_FAMILIES",
    "LeRobotCheckpoint",
    "LeRobotPolicy",
    "import_lerobot",
    "read_checkpoint",
]

log = logging.getLogger(__name__)

# LeRobot config ``type`` → EchoArena family
LEROBOT_FAMILIES = {"act": "act", "diffusion": "dp", "pi0": "pi0", "pi05": "pi05"}
LEROBOT_VERSION = "0.4.4"
INSTALL_HINT = (
    "LeRobot policies are an optional extra: install it with `bash scripts/install-lerobot.sh` "
    "(the `lerobot` extra's dependencies from pyproject.toml, torchvision into the venv's lerobot-torchvision folder, "
    f"then `pip install --no-deps lerobot=={LEROBOT_VERSION}`; "
    "a plain `pip install lerobot` would replace this project's torch)"
)
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"
PREPROCESSOR = "policy_preprocessor.json"
POSTPROCESSOR = "policy_postprocessor.json"

# torchvision for LeRobot lives outside site-packages (scripts/install-lerobot.sh puts it here): PyPI's Linux wheel is a
# CUDA build that, next to the CPU torch wheel, breaks `import torchvision` — and diffusers imports torchvision whenever
# it is installed (diffusers.training_utils, used by the world model's training, would then fail to import).
TORCHVISION_DIR = Path(os.environ.get("ECHOARENA_TORCHVISION_DIR") or Path(sys.prefix) / "lerobot-torchvision")
_torchvision_placeholders = None  # the torch.library.Library that keeps placeholder op schemas alive (see below)


def _import_torchvision():
    """Import torchvision (from ``TORCHVISION_DIR`` unless one is installed), also where its C++ ops cannot load.

    PyPI's Linux torchvision wheels are CUDA builds (``_C.so`` links ``libtorch_cuda.so``), so next to the CPU torch
    wheel the ops library fails to load — which torchvision tolerates — and ``import torchvision`` then dies in
    ``_meta_registrations`` registering fake kernels for ops that ``_C.so`` would have defined (``nms``, ``qnms``):
    ``RuntimeError: operator torchvision::nms does not exist``. Defining those schemas (no kernels) first lets the pure
    Python parts that LeRobot uses import (``models``, ``transforms``, ``ops.misc.FrozenBatchNorm2d``); calling one of
    the placeholder ops fails loudly. A torchvision whose ops do load is imported untouched.
    """
    global _torchvision_placeholders
    import importlib.util

    import torch

    if importlib.util.find_spec("torchvision") is None and TORCHVISION_DIR.is_dir():
        sys.path.append(str(TORCHVISION_DIR))
    for _ in range(8):
        try:
            import torchvision

            return torchvision
        except RuntimeError as e:
            msg = str(e)
            if not (msg.startswith("operator torchvision::") and msg.endswith("does not exist")):
                raise
            op = msg.removeprefix("operator torchvision::").split()[0]
            if _torchvision_placeholders is None:
                _torchvision_placeholders = torch.library.Library("torchvision", "DEF")
            _torchvision_placeholders.define(f"{op}(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
            log.info("torchvision's C++ ops did not load (a CUDA wheel next to CPU torch?); placeholder for %s", op)
            for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
                del sys.modules[name]
    raise ImportError("torchvision does not import: more missing C++ ops than expected; install a matching build")


def import_lerobot():
    """Import LeRobot (offline) and the modules the adapter uses; an ImportError says how to install the extra."""
    os.environ["HF_HUB_OFFLINE"] = "1"
    hub_constants = sys.modules.get("huggingface_hub.constants")
    if hub_constants is not None:  # already imported (diffusers does): its flag was read from the environment then
        hub_constants.HF_HUB_OFFLINE = True
    try:
        import lerobot
    except ImportError as e:
        raise ImportError(f"LeRobot is not installed ({e}). {INSTALL_HINT}") from e
    try:
        _import_torchvision()
        import lerobot.policies.factory  # noqa: F401  (imports every policy config, the processors and their deps)
    except ImportError as e:
        missing = getattr(e, "name", None) or e
        raise ImportError(
            f"LeRobot {getattr(lerobot, '__version__', '?')} is installed but cannot import {missing!s}. {INSTALL_HINT}"
        ) from e
    return lerobot


def _camera(key: str) -> str:
    return key.removeprefix(IMAGE_PREFIX)


@dataclass(frozen=True)
class LeRobotCheckpoint:
    """What a checkpoint's ``config.json`` says, checked against the arena (no LeRobot import needed)."""

    folder: Path
    type: str  # LeRobot's config type: act | diffusion | pi0 | pi05
    config: dict  # config.json as written
    spec: PolicySpec
    cameras: dict[str, str]  # checkpoint image key (observation.images.<camera>) → the EchoArena view that feeds it
    image_shapes: dict[str, tuple[int, int]]  # checkpoint image key → (H, W) it declares
    state_dim: int | None  # observation.state size, None where the checkpoint takes no state
    action_dim: int
    rows: int  # actions one predict_action_chunk call can give


def read_checkpoint(
    folder: str | Path,
    camera_map: dict[str, str] | None = None,
    *,
    embodiment: str = "panda",
    horizon: int | None = None,
    name: str | None = None,
) -> LeRobotCheckpoint:
    """Read and check a LeRobot checkpoint folder's ``config.json``; every mismatch with the arena is a clear error."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (a LeRobot checkpoint is a save_pretrained folder)")
    if not (folder / "config.json").is_file():
        raise FileNotFoundError(
            f"{folder}: not a LeRobot checkpoint (no config.json); PreTrainedPolicy.save_pretrained writes "
            "config.json + model.safetensors"
        )
    try:
        raw = json.loads((folder / "config.json").read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{folder / 'config.json'} is not valid JSON: {e}") from None
    kind = raw.get("type") if isinstance(raw, dict) else None
    if kind not in LEROBOT_FAMILIES:
        raise ValueError(
            f"{folder / 'config.json'}: LeRobot policy type {kind!r} is not supported; "
            f"supported types: {', '.join(LEROBOT_FAMILIES)}"
        )
    emb = robots.get(embodiment)
    inputs = raw.get("input_features") or {}
    outputs = raw.get("output_features") or {}
    images = [k for k, f in inputs.items() if f.get("type") == "VISUAL"]
    unsupported = [k for k, f in inputs.items() if f.get("type") not in ("VISUAL", "STATE")]
    if unsupported:
        raise PolicyError(f"{folder}: input features {unsupported} have no EchoArena counterpart (cameras + joints)")
    if not images:
        raise PolicyError(f"{folder}: the checkpoint declares no camera inputs (observation.images.*)")
    cameras = _map_cameras(folder, [_camera(k) for k in images], camera_map or {}, emb)
    state_dim = None
    if STATE_KEY in inputs:
        state_dim = int(np.prod(inputs[STATE_KEY]["shape"]))
        if state_dim != emb.action_dim:
            raise PolicyError(
                f"{folder}: the checkpoint's observation.state has {state_dim} values; EchoArena's {emb.name} state "
                f"has {emb.action_dim} ({', '.join(emb.action_names)})"
            )
    if ACTION_KEY not in outputs:
        raise PolicyError(f"{folder}: the checkpoint declares no 'action' output (output features: {list(outputs)})")
    action_dim = int(np.prod(outputs[ACTION_KEY]["shape"]))
    if action_dim != emb.action_dim:
        raise PolicyError(
            f"{folder}: the checkpoint's action has {action_dim} values; the {emb.name} takes {emb.action_dim} "
            f"joint targets ({', '.join(emb.action_names)})"
        )
    image_shapes = {k: (int(inputs[k]["shape"][-2]), int(inputs[k]["shape"][-1])) for k in images}
    n_obs = int(raw.get("n_obs_steps", 1))
    spec = family_spec(
        LEROBOT_FAMILIES[kind],
        frames=n_obs,
        views=tuple(dict.fromkeys(cameras.values())),
        image_size=image_shapes[images[0]],
        embodiment=emb.name,
        description=name or f"LeRobot {kind} from {folder.name}",
        **({"horizon": horizon} if horizon is not None else {}),
    )
    if kind == "diffusion":  # n_action_steps (an execution setting) can be raised to horizon - n_obs_steps + 1
        rows = int(raw["horizon"]) - n_obs + 1
        what = f"horizon {raw['horizon']} - n_obs_steps {n_obs} + 1"
    else:
        rows = int(raw.get("chunk_size", raw.get("n_action_steps", 0)))
        what = f"chunk_size {rows}"
    if rows < spec.horizon:
        raise PolicyError(
            f"{folder}: the {kind} checkpoint predicts {rows} actions per call ({what}); the arena's {spec.family} "
            f"horizon is {spec.horizon} (pass horizon={rows} to run it with shorter chunks)"
        )
    return LeRobotCheckpoint(folder, kind, raw, spec, cameras, image_shapes, state_dim, action_dim, rows)


def _map_cameras(folder: Path, cams: list[str], camera_map: dict[str, str], emb: robots.Embodiment) -> dict[str, str]:
    views = list(emb.cameras)
    targets = {_camera(c): v for v, c in camera_map.items()}
    bad_views = [v for v in camera_map if v not in views]
    bad_cams = [c for c in targets if c not in cams]
    if bad_views or bad_cams:
        problems = [f"{bad_views} are not EchoArena {emb.name} views ({views})"] if bad_views else []
        problems += [f"{bad_cams} are not checkpoint cameras ({cams})"] if bad_cams else []
        raise PolicyError(f"camera_map {camera_map}: " + "; ".join(problems))
    out, unmatched = {}, []
    for c in cams:
        view = targets.get(c, c if c in views else None)
        if view is None:
            unmatched.append(c)
        out[IMAGE_PREFIX + c] = view
    if unmatched:
        raise PolicyError(
            f"{folder}: checkpoint camera(s) {unmatched} have no EchoArena view; checkpoint cameras: {cams}, "
            f"EchoArena {emb.name} views: {views}. Pass camera_map={{view: camera}}, e.g. "
            f"camera_map={{{views[0]!r}: {unmatched[0]!r}}}"
        )
    return out


class LeRobotPolicy:
    """A LeRobot ``save_pretrained`` folder (ACT, Diffusion, π0, π0.5) behind the Policy protocol.

    ``camera_map`` maps EchoArena views to checkpoint cameras (``{"side": "top"}`` feeds ``observation.images.top``
    from the ``side`` view); checkpoint cameras it does not name are fed by the view of the same name. ``horizon``
    overrides the family's (15); ``clip`` clips every chunk to the embodiment's joint limits (off: the arena records an
    out-of-limits chunk as the episode's failure). ``seed`` seeds the sampling noise (Diffusion, π0), per episode.
    """

    def __init__(
        self,
        folder: str | Path,
        camera_map: dict[str, str] | None = None,
        *,
        embodiment: str = "panda",
        horizon: int | None = None,
        device: str = "cpu",
        seed: int = 0,
        clip: bool = False,
        name: str | None = None,
    ):
        ck = read_checkpoint(folder, camera_map, embodiment=embodiment, horizon=horizon, name=name)
        if not (ck.folder / "model.safetensors").is_file():
            raise FileNotFoundError(
                f"{ck.folder}: no model.safetensors next to config.json (an incomplete checkpoint?)"
            )
        self.checkpoint, self.folder, self.type, self.spec = ck, ck.folder, ck.type, ck.spec
        self.cameras, self.image_shapes, self.state_dim = ck.cameras, ck.image_shapes, ck.state_dim
        self.emb = robots.get(embodiment)
        self.device, self.seed, self.clip = device, seed, clip

        import_lerobot()
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class

        self._torch = torch
        try:
            cfg = PreTrainedConfig.from_pretrained(self.folder)
        except Exception as e:
            raise ValueError(f"{self.folder / 'config.json'}: LeRobot cannot parse it: {type(e).__name__}: {e}") from e
        cfg.device = device
        if hasattr(cfg, "pretrained_backbone_weights"):
            cfg.pretrained_backbone_weights = None  # would download ImageNet weights; model.safetensors has them all
        if self.type == "diffusion" and cfg.n_action_steps < self.spec.horizon:
            cfg.n_action_steps = self.spec.horizon  # fits (read_checkpoint checked it)
        self.config = cfg
        kw = {"strict": True} if self.type in ("act", "diffusion") else {}
        self.policy = get_policy_class(self.type).from_pretrained(self.folder, config=cfg, **kw)
        self.policy.eval()
        self.pre, self.post = self._processors(cfg)
        self.reset("")

    # -- construction -----------------------------------------------------------------------------------------------
    def _processors(self, cfg):
        """The saved pre/post-processor pipelines (LeRobot ≥ 0.4: normalisation lives there), or None."""
        try:
            from lerobot.policies.factory import make_pre_post_processors
        except ImportError:  # LeRobot < 0.4 normalises inside the model
            return None, None
        if not (self.folder / PREPROCESSOR).is_file() or not (self.folder / POSTPROCESSOR).is_file():
            modes = {str(getattr(m, "value", m)) for m in getattr(cfg, "normalization_mapping", {}).values()}
            if modes <= {"IDENTITY"}:
                return None, None
            raise FileNotFoundError(
                f"{self.folder}: no {PREPROCESSOR} / {POSTPROCESSOR}: LeRobot ≥ 0.4 keeps the normalisation statistics "
                "there (save the pipelines from make_pre_post_processors(config, dataset_stats=...) next to the "
                "model); a checkpoint from an older LeRobot can be converted with "
                "lerobot/processor/migrate_policy_normalization.py --pretrained-path FOLDER"
            )
        steps = [s.get("registry_name") for s in json.loads((self.folder / PREPROCESSOR).read_text())["steps"]]
        pre_over = {"device_processor": {"device": self.device}} if "device_processor" in steps else {}
        return make_pre_post_processors(cfg, pretrained_path=str(self.folder), preprocessor_overrides=pre_over)

    # -- the Policy protocol ----------------------------------------------------------------------------------------
    def reset(self, instruction: str) -> None:
        self.instruction = instruction
        self.policy.reset()
        self._last: np.ndarray | None = None  # the chunk returned last: the source of the state history
        self._calls = 0

    def _states(self, state: np.ndarray) -> list[np.ndarray]:
        n = self.spec.frames
        last = self._last
        if n > 1 and last is not None and len(last) >= n and np.allclose(last[-1], state, atol=1e-5):
            return [r.astype(np.float32) for r in last[-n:-1]] + [state]
        return [state] * n

    def _batch(self, obs: PolicyObservation, t: int, state: np.ndarray) -> dict:
        torch = self._torch
        n = self.spec.frames
        batch = {}
        for key, view in self.cameras.items():
            if view not in obs.frames:
                raise PolicyError(f"the observation has no {view!r} view (has {list(obs.frames)}) for {key}")
            frames = np.asarray(obs.frames[view])
            if frames.ndim != 4 or frames.shape[-1] != 3:
                raise PolicyError(f"obs.frames[{view!r}] has shape {list(frames.shape)}; expected [f, H, W, 3]")
            frame = frames[max(len(frames) - n + t, 0)]
            img = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)[None].float() / 255.0
            if tuple(img.shape[-2:]) != self.image_shapes[key]:
                img = torch.nn.functional.interpolate(
                    img, size=self.image_shapes[key], mode="bilinear", align_corners=False, antialias=True
                )
            batch[key] = img.to(self.device)
        if self.state_dim is not None:
            batch[STATE_KEY] = torch.from_numpy(state)[None].to(self.device)
        batch["task"] = [obs.instruction or self.instruction]
        if self.pre is not None:
            batch = self.pre(batch)
        # the pipeline returns a whole transition (action, reward, ... as None): keep the observation and the task
        return {k: v for k, v in batch.items() if v is not None and k != ACTION_KEY}

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        torch = self._torch
        state = np.asarray(obs.state, np.float32).reshape(-1)
        if self.state_dim is not None and state.shape != (self.state_dim,):
            raise PolicyError(f"obs.state has {state.size} values; the checkpoint takes {self.state_dim}")
        states = self._states(state)
        H = self.spec.horizon
        with torch.random.fork_rng(devices=[] if self.device == "cpu" else None), torch.inference_mode():
            torch.manual_seed(self.seed * 100_003 + self._calls)
            steps = [self._batch(obs, t, s) for t, s in enumerate(states)]
            chunk = self._predict(steps, H)
            if self.post is not None:
                chunk = self.post(chunk)
        self._calls += 1
        a = chunk.detach().to("cpu", torch.float32).numpy()
        a = a.reshape(-1, a.shape[-1]) if a.ndim == 3 and a.shape[0] == 1 else a
        if a.ndim != 2 or a.shape[1] != self.emb.action_dim:
            raise PolicyError(
                f"LeRobot {self.type} returned actions of shape {list(chunk.shape)}; the {self.emb.name} needs "
                f"[{H}, {self.emb.action_dim}]"
            )
        if len(a) < H:
            raise PolicyError(f"LeRobot {self.type} returned {len(a)} actions; the spec's horizon is {H}")
        a = a[:H].astype(np.float64)
        if not np.isfinite(a).all():
            raise PolicyError(f"LeRobot {self.type} returned non-finite actions")
        if self.clip:
            a = self.emb.clip_actions(a)
        self._last = a
        return a

    def _predict(self, steps: list[dict], H: int):
        """Normalised actions [1, ≥ H, A] for the observation history ``steps`` (oldest first)."""
        torch = self._torch
        policy = self.policy
        last = steps[-1]
        if not hasattr(policy, "predict_action_chunk"):
            policy.reset()  # LeRobot < 0.3: the chunk comes out of select_action's queue one action at a time
            return torch.stack([policy.select_action(dict(last)) for _ in range(H)], dim=1)
        if self.type == "diffusion":  # predict_action_chunk reads its queues: fill them with the arena's history
            from lerobot.policies.utils import populate_queues

            policy.reset()
            for b in steps:
                last = dict(b)
                last["observation.images"] = torch.stack([b[k] for k in self.cameras], dim=-4)
                populate_queues(policy._queues, last)
        return policy.predict_action_chunk(last)
