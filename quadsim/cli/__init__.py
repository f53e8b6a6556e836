"""The ``quadsim`` command. The only place that wires the simulator and the controllers together.

Each subcommand lives in its own module with ``register(subparsers)``; user mistakes become one
line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

from quadsim.errors import QuadsimError

# Subcommand modules, in the order ``quadsim --help`` lists them.
COMMANDS = ("fly", "check", "figures", "render", "replay", "compare", "bench", "sweep_horizon", "sweep")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit code 2 (argparse's own convention)
        self.exit(2, f"quadsim: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    return _build()[0]


def _build() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    parser = _Parser(prog="quadsim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"quadsim.cli.{name}").register(sub)
    return parser, sub.choices


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """Parse argv; an unknown option is reported by the subcommand's parser (its --help)."""
    parser, subcommands = _build()
    args, extra = parser.parse_known_args(argv)
    if extra:
        subcommands[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run the ``quadsim`` command; returns the exit code (0 ok, 1 a run ended early, 2 a mistake)."""
    try:
        args = _parse(argv)
    except SystemExit as exc:  # argparse's --help (0) and option errors (2), as a return value
        return int(exc.code or 0)
    # SIGTERM (a job scheduler, `kill`) unwinds like Ctrl-C, so that logs are finished and
    # partial files removed; during a flight the runner ends the run between steps instead.
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if main_thread else None
    try:
        return int(args.func(args) or 0)
    except (QuadsimError, ValueError, FileNotFoundError) as exc:
        # Settings are validated where they are built and raise ValueError with the fix in the
        # message; QUADSIM_DEBUG=1 shows the traceback when one is a bug rather than a mistake.
        if os.environ.get("QUADSIM_DEBUG"):
            raise
        print(f"quadsim: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. head, which stopped reading
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("quadsim: interrupted", file=sys.stderr)
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(_signum: int, _frame) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
