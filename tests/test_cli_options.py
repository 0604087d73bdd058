"""Every ``echoarena`` command keeps its options: each parser's flags, defaults, types, choices and help, read from
``build_parser`` and compared with the snapshot in ``cli_options.json``.

A change to the command line shows here as a diff of that file; regenerate it on purpose with
``python tests/test_cli_options.py`` and review the diff.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

SNAPSHOT = Path(__file__).with_name("cli_options.json")


def _type_name(t: Any) -> str | None:
    """A type's name, without a leading underscore: where the converter is defined is not part of the interface."""
    return None if t is None else getattr(t, "__name__", repr(t)).lstrip("_")


def _action(a: argparse.Action) -> dict[str, Any]:
    return {
        "dest": a.dest,
        "flags": list(a.option_strings),
        "action": type(a).__name__,
        "default": repr(a.default),
        "nargs": repr(a.nargs),
        "const": repr(a.const),
        "type": _type_name(a.type),
        "choices": None if a.choices is None else repr(list(a.choices)),
        "required": a.required,
        "metavar": repr(a.metavar),
        "help": a.help,
    }


def parser_snapshot(parser: argparse.ArgumentParser, helps: dict[str, str | None] | None = None) -> dict[str, Any]:
    """``{prog: {...}}`` for this parser and every subcommand below it, in the order they were added."""
    out: dict[str, Any] = {}
    subs: list[tuple[str, argparse.ArgumentParser]] = []
    actions = []
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if isinstance(a, argparse._SubParsersAction):
            sub_helps = {c.dest: c.help for c in a._choices_actions}
            actions.append(
                {"dest": a.dest, "subcommands": list(a.choices), "required": a.required, "metavar": a.metavar}
            )
            subs += [(name, p) for name, p in a.choices.items()]
            continue
        actions.append(_action(a))
    out[parser.prog] = {
        "description": parser.description,
        "formatter": parser.formatter_class.__name__,
        "actions": actions,
        "exclusive": [[x.dest for x in g._group_actions] for g in parser._mutually_exclusive_groups],
        "defaults": {k: "<callable>" if callable(v) else repr(v) for k, v in sorted(parser._defaults.items())},
    }
    if helps is not None:
        out[parser.prog]["help"] = helps.get(parser.prog.rsplit(" ", 1)[-1])
    for _name, p in subs:
        out |= parser_snapshot(p, sub_helps)
    return out


def _current() -> dict[str, Any]:
    from echoarena.cli import build_parser

    return json.loads(json.dumps(parser_snapshot(build_parser())))


def test_every_command_keeps_its_options():
    expected = json.loads(SNAPSHOT.read_text())
    current = _current()
    assert list(current) == list(expected), "the commands or their order changed"
    for prog, want in expected.items():
        assert current[prog] == want, f"`{prog}` changed"


def test_a_config_takes_the_arguments_named_like_its_fields():
    from echoarena.cli.arguments import config_from_args

    @dataclass
    class Cfg:
        steps: int = 10
        width: int = 8
        name: str = "a"

    args = argparse.Namespace(steps=None, width=None, name="b", quiet=True)
    assert config_from_args(Cfg, args) == Cfg(steps=None, width=None, name="b")  # None is passed on as given
    assert config_from_args(Cfg, args, optional=("width",)) == Cfg(steps=None, width=8, name="b")
    assert config_from_args(Cfg, args, optional=True, name="c") == Cfg(steps=10, width=8, name="c")
    assert config_from_args(Cfg, args, base=Cfg(width=3), optional=True) == Cfg(steps=10, width=3, name="b")
    with pytest.raises(TypeError, match="no field"):
        config_from_args(Cfg, args, nme="c")


if __name__ == "__main__":
    SNAPSHOT.write_text(json.dumps(_current(), indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {SNAPSHOT}", file=sys.stderr)
