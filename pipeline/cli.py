"""What every job's command line shares: range-checked argument types and the user-error line.

A job parses its arguments before importing anything heavy (torch, Ray, mlflow), so that
``--help`` and a bad flag answer in about a second; errors found after parsing are one line,
``<job>: error: <what and where>``, and exit 2, as argparse exits for a bad flag.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

EXIT_USAGE = 2  # a user error


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The module docstring as written, and each flag's default after its help line (unless
    the help already says it, or there is none to show: required, a switch, empty)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        default = action.default
        if (
            "default" in help_text
            or action.required
            or default is None
            or default is False
            or default in ("", [], argparse.SUPPRESS)  # nothing worth showing
            or isinstance(action, argparse._StoreConstAction)  # a switch: its default says nothing
        ):
            return help_text
        return f"{help_text} (default: %(default)s)"


def fail(prog: str, message: str) -> int:
    """Print a user error as one line (no usage block, no traceback); return the exit code."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def _number(text: str, kind: type) -> float:
    try:
        return kind(text)
    except ValueError:
        name = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {name}") from None


def at_least(low: float, kind: type = int) -> Callable[[str], float]:
    """An argparse type: a number of ``kind`` that is at least ``low``."""

    def parse(text: str) -> float:
        value = _number(text, kind)
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def positive(text: str) -> float:
    """An argparse type: a number above 0."""
    value = _number(text, float)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be above 0, got {value}")
    return value


def share(text: str) -> float:
    """An argparse type: a number in [0, 1]."""
    value = _number(text, float)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value
