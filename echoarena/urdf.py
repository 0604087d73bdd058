"""Reading URDFs: resolving ``package://`` mesh paths, joint limits, and turning a URDF into a MuJoCo spec.

Pinocchio and MuJoCo must read the *same* kinematic tree for the FK-vs-simulator test to mean anything, so both are
fed from here.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from functools import cache
from pathlib import Path

__all__ = ["resolve_packages", "joint_limits", "actuated_joints", "last_frame", "mujoco_spec"]

_ACTUATED = ("revolute", "prismatic", "continuous")


def _package_root(urdf: Path) -> Path:
    """Folder that ``package://example-robot-data/`` (or ``package://<pkg>/``) refers to, found by walking up."""
    for parent in urdf.resolve().parents:
        if parent.name == "robots":
            return parent.parent
    return urdf.resolve().parent.parent


def resolve_packages(urdf: Path, text: str | None = None) -> str:
    """URDF text with ``package://<pkg>/...`` replaced by absolute paths that exist on this machine."""
    urdf = Path(urdf)
    text = urdf.read_text() if text is None else text
    root = _package_root(urdf)

    def repl(m: re.Match) -> str:
        rest = m.group(2)
        for cand in (root / rest, root / m.group(1) / rest, urdf.resolve().parent.parent / rest):
            if cand.exists():
                return str(cand)
        return str(root / rest)

    return re.sub(r"package://([^/]+)/([^\"']+)", repl, text)


@cache
def _tree(urdf: Path) -> ET.Element:
    try:
        return ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as e:
        raise ValueError(f"cannot read URDF {urdf}: {e}") from e


def joint_limits(urdf: Path) -> dict[str, tuple[float, float]]:
    """``{joint: (lower, upper)}`` for actuated joints; continuous joints get ``(-inf, inf)``."""
    out = {}
    for j in _tree(Path(urdf)).iter("joint"):
        kind = j.get("type")
        if kind not in _ACTUATED:
            continue
        lim = j.find("limit")
        if kind == "continuous" or lim is None:
            out[j.get("name")] = (float("-inf"), float("inf"))
        else:
            out[j.get("name")] = (float(lim.get("lower", "-inf")), float(lim.get("upper", "inf")))
    return out


def actuated_joints(urdf: Path) -> list[str]:
    """Actuated joints that are not mimics, in file order."""
    return [
        j.get("name") for j in _tree(Path(urdf)).iter("joint") if j.get("type") in _ACTUATED and j.find("mimic") is None
    ]


def last_frame(urdf: Path) -> str:
    """The child link of the last joint in the file: a reasonable default end-effector frame for a serial arm."""
    joints = list(_tree(Path(urdf)).iter("joint"))
    if not joints:
        raise ValueError(f"{urdf} has no joints")
    return joints[-1].find("child").get("link")


def mujoco_spec(urdf: Path, *, keep_fixed_bodies: bool = True):
    """A ``mujoco.MjSpec`` of the URDF, using its collision meshes (MuJoCo cannot read the visual .dae files).

    ``keep_fixed_bodies`` turns off MuJoCo's fusing of bodies joined by fixed joints, so frames such as
    ``panda_hand`` and ``panda_hand_tcp`` stay bodies whose poses can be read back.
    """
    import mujoco

    urdf = Path(urdf)
    text = resolve_packages(urdf)
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    text = re.sub(r"<visual\s[^>]*>.*?</visual>", "", text, flags=re.S)
    # Gazebo plugins and transmissions mean nothing to MuJoCo.
    text = re.sub(r"<gazebo.*?</gazebo>", "", text, flags=re.S)
    fuse = "false" if keep_fixed_bodies else "true"
    text = re.sub(
        r"(<robot\b[^>]*>)",
        rf'\1<mujoco><compiler fusestatic="{fuse}" discardvisual="false" balanceinertia="true" '
        r'strippath="false"/></mujoco>',
        text,
        count=1,
    )
    text = re.sub(r'\s+xmlns:xacro="[^"]*"', "", text)
    try:
        return mujoco.MjSpec.from_string(text)
    except Exception as e:  # mujoco raises ValueError with the parser's message
        raise ValueError(f"MuJoCo could not load {urdf}: {e}") from e
