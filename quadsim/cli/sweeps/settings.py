"""A sweep flight's settings are ``quadsim fly`` options: parsed by fly's own parser, so every row reproduces.

A flight is a dict ``{setting: value}`` whose keys are the dests of fly's options (``r_weight``
for ``--r-weight``), without its output and video options. :func:`fly_argv` turns it into the
``quadsim fly`` arguments and :func:`parse` into the Namespace fly's builders take; argparse's
own types validate every value. :func:`columns` flattens the resolved settings for a table row.
"""

from __future__ import annotations

import argparse
import functools
import shlex
from typing import Any

from quadsim.errors import QuadsimError

# fly's option groups that describe outputs, not the flight (a sweep names its own outputs).
_OUTPUT_GROUPS = ("output", "video")
_NOT_SETTINGS = ("help", "json")


class _RaisingParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # a sweep reports the bad setting itself
        raise QuadsimError(message)


@functools.cache
def fly_parser() -> argparse.ArgumentParser:
    """``quadsim fly``'s argument parser, raising QuadsimError instead of exiting."""
    from quadsim.cli import fly

    sub = _RaisingParser(prog="quadsim").add_subparsers(parser_class=_RaisingParser)
    fly.register(sub)
    return sub.choices["fly"]


@functools.cache
def actions() -> dict[str, argparse.Action]:
    """The sweepable settings: fly option dest -> its argparse action."""
    parser = fly_parser()
    excluded = {a.dest for g in parser._action_groups if g.title in _OUTPUT_GROUPS for a in g._group_actions}
    return {a.dest: a for a in parser._actions if a.dest not in excluded and a.dest not in _NOT_SETTINGS}


def components(name: str) -> tuple[str, ...]:
    """Column names of a setting: itself, or one per value of a multi-value option (start_x, ...)."""
    action = actions()[name]
    if isinstance(action.nargs, int) and isinstance(action.metavar, tuple):
        return tuple(f"{name}_{m.lower()}" for m in action.metavar)
    return (name,)


def normalize(key: str) -> str:
    """A setting name as written in a spec (``r-weight`` or ``r_weight``), checked against fly's options."""
    name = key.replace("-", "_")
    if name not in actions():
        raise QuadsimError(f"unknown setting {key!r}; valid settings: {', '.join(actions())}")
    return name


def fly_argv(flight: dict[str, Any]) -> list[str]:
    """The ``quadsim fly`` arguments of a flight (floats written to round-trip exactly)."""
    argv: list[str] = []
    for name, value in flight.items():
        action = actions()[name]
        flag = action.option_strings[-1]
        if action.nargs == 0:  # a switch such as --nmpc-compile
            if not isinstance(value, bool):
                raise QuadsimError(f"setting {name} is a switch: true or false, got {value!r}")
            argv += [flag] if value else []
        elif isinstance(action.nargs, int):
            values = list(value) if isinstance(value, (list, tuple)) else [value]
            if len(values) != action.nargs:
                raise QuadsimError(f"setting {name} takes {action.nargs} numbers, got {value!r}")
            argv += [flag, *map(_token, values)]
        else:
            argv += [flag, _token(value)]
    return argv


def _token(value: Any) -> str:
    if isinstance(value, bool) or isinstance(value, (list, tuple, dict)):
        raise QuadsimError(f"expected a single number or word, got {value!r}")
    return repr(value) if isinstance(value, float) else str(value)


def parse(flight: dict[str, Any]) -> argparse.Namespace:
    """fly's Namespace for a flight (defaults for what it does not set); QuadsimError naming a bad value."""
    argv = fly_argv(flight)
    try:
        return fly_parser().parse_args(argv)
    except QuadsimError as exc:
        raise QuadsimError(f"{exc} in flight {shlex.join(argv)}") from None


def command(flight: dict[str, Any]) -> str:
    """The ``quadsim fly`` command line that flies the same flight."""
    return shlex.join(["quadsim", "fly", *fly_argv(flight)])


def columns() -> list[str]:
    """The setting columns of a results row: every sweepable setting, multi-value ones flattened."""
    return [c for name in actions() for c in components(name)]


def resolved(args: argparse.Namespace) -> dict[str, Any]:
    """Every setting of a parsed flight, flattened to :func:`columns` (None where fly's default applies)."""
    row: dict[str, Any] = {}
    for name in actions():
        value, names = getattr(args, name), components(name)
        if len(names) > 1:
            row.update(zip(names, value if value is not None else [None] * len(names)))
        else:
            row[name] = value
    return row
