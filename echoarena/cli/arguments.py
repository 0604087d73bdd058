"""What the commands share: argument types, the config a command builds from its parsed arguments, and the command
line a run records in its outputs."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from collections.abc import Collection
from typing import Any, TypeVar

C = TypeVar("C")


def size(text: str) -> tuple[int, int]:
    """``HEIGHTxWIDTH`` (such as ``96x96``) as ``(height, width)``."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 96x96, got {text!r}") from None
    return h, w


def ratio(text: str) -> float | None:
    """A fraction in [0, 1], or ``natural`` (None: no balancing, the share of successes the experts reach)."""
    if text.lower() == "natural":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1] or 'natural', got {text!r}") from None


def add_detail_carry(parser: argparse.ArgumentParser, where: str = "") -> None:
    """``--detail-carry T`` (``echoarena.wm.detail_carry``), checked where it is parsed so the error names the flag."""
    from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY, check_detail_carry

    def threshold(text: str) -> float:
        try:
            return check_detail_carry(text, "--detail-carry")
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix("--detail-carry: ")) from None

    parser.add_argument(
        "--detail-carry",
        type=threshold,
        default=DEFAULT_DETAIL_CARRY,
        metavar="T",
        help="decoded frames keep the first observation's detail where they still match its codec round trip, "
        f"faded out by a difference of T x 255 (default {DEFAULT_DETAIL_CARRY:g}; 0: frames as decoded{where})",
    )


def config_from_args(
    cls: type[C],
    args: argparse.Namespace,
    *,
    base: C | None = None,
    optional: Collection[str] | bool = (),
    **values: Any,
) -> C:
    """A ``cls`` dataclass whose fields take the parsed argument of the same name, so a flag reaches its config by
    being named like the field, with no copying by hand.

    ``values`` set fields directly, for a flag named otherwise or a value converted first. A field in ``optional``
    (every field, with True) whose flag was not given (None) keeps its default: the dataclass's, or ``base``'s
    value when a config is given to start from (as one read from a file that flags override).
    """
    fields = [f for f in dataclasses.fields(cls) if f.init]  # type: ignore[arg-type]
    unknown = sorted(set(values) - {f.name for f in fields})
    if unknown:
        raise TypeError(f"{cls.__name__} has no field(s) {unknown}")
    kwargs = dict(values)
    for f in fields:
        if f.name in kwargs or not hasattr(args, f.name):
            continue
        value = getattr(args, f.name)
        if value is None and (optional is True or (optional is not False and f.name in optional)):
            continue
        kwargs[f.name] = value
    return cls(**kwargs) if base is None else dataclasses.replace(base, **kwargs)  # type: ignore[type-var]


def command_line() -> str:
    """This process's command as the user would type it, recorded in what a run writes so it can be repeated."""
    return "echoarena " + shlex.join(sys.argv[1:])
