"""Learning-rate schedules, one definition for the world model's training (``echoarena train``) and the policies'
(``echoarena train-policy``): ``constant``, or ``cosine`` — a half cosine from the peak lr to 0 at a stage's last step,
the cool-down stage of a stable-then-decay recipe."""

from __future__ import annotations

import math

LR_SCHEDULES = ("constant", "cosine")


def lr_at(lr: float, schedule: str, done: int, total: int) -> float:
    """The learning rate of the optimiser step taken after ``done`` of a stage's ``total`` steps."""
    if schedule == "constant":
        return float(lr)
    return float(lr) * 0.5 * (1.0 + math.cos(math.pi * min(done, total) / total))
