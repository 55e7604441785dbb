"""Shared entry-point wrapper: bad input ends the command with one line naming the problem."""

from __future__ import annotations

from collections.abc import Callable

#: errors that mean bad input (a field, key or file); anything else keeps its traceback
USER_ERRORS = (ValueError, KeyError, FileNotFoundError, RuntimeError)


def run_cli(entry: Callable[[], object], name: str) -> None:
    """Call a draccus-wrapped ``entry``; turn a user error into ``<name>: error: <message>`` and exit 1."""
    try:
        entry()
    except USER_ERRORS as e:
        raise SystemExit(f"{name}: error: {e}") from e
