"""The product's one input-error type.

Every stage raises :class:`InputError` for bad input; the CLI turns it into one
line on stderr and exit status 2. Anything else is an internal failure (status 1).
"""
from __future__ import annotations

import os


class InputError(Exception):
    """Bad user input: names the offending file (or option) and the problem."""

    def __init__(self, source: str | os.PathLike, problem: str):
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")


def require_file(path: str | os.PathLike) -> None:
    """An input error unless ``path`` is an existing, non-empty regular file."""
    import pathlib

    path = pathlib.Path(path)
    if not path.exists():
        raise InputError(path, "file does not exist")
    if not path.is_file():
        raise InputError(path, "is not a file")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
