"""Where an exported world model lives and what marks it as one: shared by training (which writes it) and the
world model (which reads it), so neither imports the other for a path rule."""

from __future__ import annotations

from pathlib import Path

__all__ = ["MODEL_FORMAT", "default_model_path", "model_folder"]

MODEL_FORMAT = "echoarena-world-model/1"


def default_model_path() -> Path:
    """The shipped twin world model (``joint`` interface)."""
    return Path(__file__).resolve().parent.parent / "models" / "twin-joint"


def model_folder(path: str | Path | None = None) -> Path:
    """The exported model a path names: the folder itself, or a run folder's ``model/`` (not its checkpoints)."""
    path = Path(path) if path else default_model_path()
    return path / "model" if (path / "model" / "echoarena.json").is_file() else path
