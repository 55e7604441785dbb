"""Shared entry-point wrapper: bad input ends the command with one line naming the problem."""

from __future__ import annotations

import logging
from collections.abc import Callable

from draccus.utils import ParsingError

#: errors that mean bad input (a field, key or file); anything else keeps its traceback
USER_ERRORS = (ValueError, KeyError, FileNotFoundError, RuntimeError, ParsingError)


def run_cli(entry: Callable[[], object], name: str) -> None:
    """Call a draccus-wrapped ``entry`` with INFO logging; a user error becomes ``<name>: error: <message>``."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    try:
        entry()
    except USER_ERRORS as e:
        message = str(e)
        if isinstance(e, ParsingError) and e.__cause__ is not None:  # a config's own validation message
            message = f"{message} {e.__cause__}"
        raise SystemExit(f"{name}: error: {message}") from e
