"""A trained ACT or Diffusion Policy checkpoint (``echoarena train-policy``) behind the Policy protocol.

Both families (``policies.act``, ``policies.diffusion``) read pixels (every view, resized to ``image_size``), the
commanded joints and the task, and predict a chunk of joint targets; both are diffusers ``ModelMixin``/``ConfigMixin``
models, so a checkpoint is a folder, and ``policy.json`` beside the weights says which family it is.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from echoarena import robots
from policies.act import ACTModel
from policies.base import PolicyObservation, PolicySpec
from policies.diffusion import DPModel

__all__ = ["MODEL_CLASSES", "LearnedPolicy"]

MODEL_CLASSES = {"act": ACTModel, "dp": DPModel}  # policy.json's family → the model class of its weights


class LearnedPolicy:
    """A trained ACT or DP checkpoint folder (from ``echoarena train-policy``) behind the Policy protocol."""

    def __init__(self, folder: str | Path, seed: int = 0, name: str | None = None):
        folder = Path(folder)
        if not (folder / "policy.json").is_file():
            raise FileNotFoundError(
                f"{folder}: not a policy checkpoint (no policy.json); train one with `echoarena train-policy`"
            )
        self.meta = json.loads((folder / "policy.json").read_text())
        cls = MODEL_CLASSES[self.meta["family"]]
        self.model = cls.from_pretrained(folder, torch_dtype=torch.float32, low_cpu_mem_usage=False).eval()
        s = int(self.meta["image_size"])
        self.n_obs = int(getattr(self.model.config, "n_obs", 1))
        self.spec = PolicySpec(
            family=self.meta["family"],
            horizon=15,
            frames=self.n_obs,
            views=tuple(self.meta["cameras"]),
            image_size=(s, s),
            description=name or f"{self.meta['family']} at {self.meta['step']} steps",
        )
        self.mean = np.asarray(self.meta["action_mean"], np.float32)
        self.std = np.asarray(self.meta["action_std"], np.float32)
        self.lo, self.hi = robots.get(self.spec.embodiment).action_bounds()
        self.seed = seed

    def reset(self, instruction: str) -> None:
        tasks = list(self.model.config.tasks or [])
        if tasks and instruction not in tasks:
            raise ValueError(
                f"instruction {instruction!r}: this {self.meta['family']} policy was trained on {tasks}; "
                "train it on data of this task to use it here"
            )
        self.task = torch.tensor([tasks.index(instruction)]) if tasks else None
        self.gen = torch.Generator().manual_seed(self.seed)
        self.last_chunk: np.ndarray | None = None

    def _state_history(self, state: np.ndarray) -> np.ndarray:
        """The proprioception of the last ``n_obs`` *control steps* (as in training), not of the last calls: a call
        comes every chunk, so the earlier steps' commands are the previous chunk's tail (the start pose before any)."""
        past = [] if self.last_chunk is None else list(self.last_chunk[:-1])
        steps = ([state] * self.n_obs + past + [state])[-self.n_obs :]
        return (np.stack(steps) - self.mean) / self.std

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        raw = np.asarray(obs.state, np.float32)
        hist = self._state_history(raw).astype(np.float32)
        state = hist[-1]
        imgs = torch.from_numpy(np.stack([obs.frames[v][-self.n_obs :] for v in self.spec.views]))[None]
        with torch.no_grad():
            if self.meta["family"] == "dp":
                pred = self.model.predict(imgs, torch.from_numpy(hist)[None], self.gen, task=self.task)[0, 1:16]
            else:
                pred = self.model.predict(imgs, torch.from_numpy(state)[None], task=self.task)[0]
        chunk = np.clip(pred.numpy() * self.std + self.mean, self.lo, self.hi)
        self.last_chunk = chunk
        return chunk
