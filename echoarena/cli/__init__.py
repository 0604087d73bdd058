"""The ``echoarena`` command line, one module per command group (``twin``, ``world_model``, ``service``, …); each
subcommand's ``--help`` says what it does. ``arguments`` holds what they share, ``app`` puts them together."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports MuJoCo: headless rendering

from echoarena.cli.app import build_parser, main  # noqa: E402

__all__ = ["build_parser", "main"]
