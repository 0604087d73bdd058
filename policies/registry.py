"""Named reference policies for the twin: a spread of skill, all acting from pixels.

Two kinds: scripted visual-servo policies with skill knobs, and the learned DP / ACT checkpoints shipped under
``echoarena/models/policies/<name>/`` (trained by ``make twin-policies``, one folder per training budget, each with
its card). ``make(name, seed)`` builds a fresh instance for one episode. The twin success rates these names reach are
measured by ``python -m benchmarks.reference_policies`` (results in BENCHMARKS.md), never assumed here.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from policies.base import Policy
from policies.random_walk import RANDOM_WALK, RandomWalkPolicy
from policies.remote import is_remote, remote_policy
from policies.visual_servo import ServoSkill, VisualServoPolicy

__all__ = [
    "BUILTIN",
    "LEARNED_DIR",
    "REFERENCE",
    "ReferencePolicy",
    "get",
    "learned_policies",
    "make",
    "names",
    "servo_from_spec",
]

LEARNED_DIR = Path(__file__).resolve().parent.parent / "echoarena" / "models" / "policies"


@dataclass(frozen=True)
class ReferencePolicy:
    name: str
    description: str
    build: Callable[[int], Policy]
    skill: str = ""  # what sets its skill, in a few words (the benchmark tables' column)
    folder: Path | None = None  # a learned policy's checkpoint folder (its weights name the policy's version)


def _servo(name: str, desc: str, **skill) -> ReferencePolicy:
    s = ServoSkill(**skill)
    knobs = ", ".join(f"{k}={v}" for k, v in skill.items()) or "clean"
    return ReferencePolicy(name, f"{desc} ({knobs})", lambda seed: VisualServoPolicy(s, seed=seed, name=name), knobs)


REFERENCE: dict[str, ReferencePolicy] = {
    p.name: p
    for p in (
        _servo("servo-expert", "locates objects by colour, re-looks before grasping"),
        _servo("servo-steady", "a little joint jitter", noise=0.006),
        _servo("servo-noservo", "no second look before grasping, small bias", servo=False, bias=0.012),
        _servo("servo-biased", "a systematic 2 cm localisation error", bias=0.02, servo=False),
        _servo("servo-slow", "moves slowly and may run out of time", slowness=1.2),
        _servo("servo-shaky", "strong joint jitter", noise=0.02),
        _servo("servo-confused", "goes for the wrong spot half of the time", confusion=0.5),
        _servo("servo-clumsy", "jitter, bias and no second look", noise=0.025, bias=0.025, servo=False),
        _servo("servo-lost", "goes for the wrong spot most of the time, no second look", confusion=0.85, servo=False),
    )
}


def _learned(folder: Path, name: str) -> ReferencePolicy:
    from policies.learned import LearnedPolicy

    meta = json.loads((folder / "policy.json").read_text())
    family = meta["family"].upper()
    if meta.get("train", {}).get("backbone") == "transformer":
        family += "-T"  # the transformer-backbone DP: the same family, another denoiser
    prior = int(meta.get("init_steps", 0))  # a second stage (`train-policy --init`): the steps before it
    cool = " (cosine)" if meta.get("train", {}).get("lr_schedule") == "cosine" else ""
    steps = (f"{prior} + {meta['step']}" if prior else f"{meta['step']}") + cool
    skill = f"{family}, {steps} steps on {meta['episodes']} demos"
    if meta.get("train", {}).get("vision_init"):
        skill += f", vision from {Path(meta['train']['vision_init']).name}"
    desc = f"{family} trained on {meta['episodes']} twin episodes for {steps} steps (card: "
    try:
        desc += f"{(folder / 'README.md').relative_to(Path.cwd())})"
    except ValueError:
        desc += f"{folder / 'README.md'})"
    return ReferencePolicy(name, desc, lambda seed: LearnedPolicy(folder, seed=seed, name=name), skill, folder)


def learned_policies(root: Path = LEARNED_DIR) -> dict[str, ReferencePolicy]:
    """Every trained checkpoint folder (with a ``policy.json``) under ``root``, named by its folder."""
    if not root.is_dir():
        return {}
    return {f.name: _learned(f, f.name) for f in sorted(root.iterdir()) if (f / "policy.json").is_file()}


REFERENCE.update(learned_policies())

# Policies for any robot and scene, named but not among the twin's reference pool (``names()``, a leaderboard's "all").
BUILTIN: dict[str, ReferencePolicy] = {
    RANDOM_WALK: ReferencePolicy(
        RANDOM_WALK,
        "random walk from its last commanded joints, inside the robot's limits; ignores frames and instruction",
        lambda seed: RandomWalkPolicy(seed=seed),
        "random",
    )
}


SERVO_SPEC = "servo:"  # a scripted servo with knobs given in its name: servo:noise=0.01,bias=0.015,servo=off
# What each numeric knob may be: noise (rad) and bias (m) up to where the arm no longer reaches the table's objects,
# slowness as a factor on every segment's duration, confusion a probability, pixel_noise in pixels.
SERVO_KNOB_RANGES = {
    "noise": (0.0, 0.2),
    "bias": (0.0, 0.2),
    "slowness": (0.2, 5.0),
    "confusion": (0.0, 1.0),
    "pixel_noise": (0.0, 50.0),
}


def _knob(key: str, text: str, name: str) -> float | bool:
    """One ``key=value`` of a ``servo:`` name, checked against the range the servo can act with."""
    fields = ServoSkill.__dataclass_fields__
    if key not in fields:
        raise ValueError(f"policy {name!r}: unknown servo knob {key!r}; knobs are {', '.join(fields)}")
    if key == "servo":
        if text.lower() not in ("on", "off", "true", "false", "1", "0"):
            raise ValueError(f"policy {name!r}: servo={text!r}; write servo=on or servo=off")
        return text.lower() in ("on", "true", "1")
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"policy {name!r}: {key}={text!r} is not a number") from None
    low, high = SERVO_KNOB_RANGES[key]
    if not (low <= value <= high):  # also refuses nan
        raise ValueError(f"policy {name!r}: {key}={text} is outside [{low}, {high}]")
    return value


def servo_from_spec(name: str) -> ReferencePolicy:
    """A visual servo whose skill knobs the name spells (``servo:noise=0.01,confusion=0.3,servo=off``), so a sweep
    of skill levels — off-pool policies for judge data, or a controlled ranking experiment — needs no code change.
    The knobs are ``ServoSkill``'s fields; one left out keeps its default (the expert's)."""
    body = name[len(SERVO_SPEC) :]
    skill: dict[str, float | bool] = {}
    for part in filter(None, body.split(",")):
        key, eq, text = part.partition("=")
        if not eq:
            raise ValueError(f"policy {name!r}: {part!r} is not key=value (e.g. servo:noise=0.01,servo=off)")
        if key.strip() in skill:
            raise ValueError(f"policy {name!r}: knob {key.strip()!r} given twice")
        skill[key.strip()] = _knob(key.strip(), text.strip(), name)
    return _servo(name, "a visual servo with the knobs its name gives", **skill)


def names() -> list[str]:
    return list(REFERENCE)


def get(name: str) -> ReferencePolicy:
    """A reference policy by name, or a checkpoint folder of `echoarena train-policy` (``OUT/step-N``) by its path, so
    a policy being trained can be rolled out and ranked before it is shipped under a name."""
    if name in REFERENCE:
        return REFERENCE[name]
    if name in BUILTIN:
        return BUILTIN[name]
    if name.startswith(SERVO_SPEC):
        return servo_from_spec(name)
    if is_remote(name):  # a policy server's address: ws://HOST:PORT?views=… (openpi) or http://… (policies.remote)
        return remote_policy(name)
    folder = Path(name)
    if (folder / "policy.json").is_file():
        return _learned(folder, name)
    hint = " (that folder holds no policy.json: pass a train-policy checkpoint, OUT/step-N)" if folder.is_dir() else ""
    raise ValueError(
        f"policy {name!r} is unknown{hint}; name one `echoarena policies` lists ({', '.join([*REFERENCE, *BUILTIN])}) "
        "or a checkpoint folder written by `echoarena train-policy`, a servo with knobs (servo:noise=0.01,servo=off), "
        "or a policy server's address "
        "(ws://HOST:PORT?views=… for openpi, http://HOST:PORT?… for EchoArena's HTTP protocol)"
    )


def make(name: str, seed: int = 0, embodiment=None) -> Policy:
    """A fresh instance for one episode; ``embodiment`` (the environment's robot) is for the policies that act for
    any robot (``BUILTIN``); the others know theirs."""
    if name == RANDOM_WALK:
        return RandomWalkPolicy(embodiment, seed=seed)
    return get(name).build(seed)
