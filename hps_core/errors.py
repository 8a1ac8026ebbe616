"""The product's one input-error type.

Every stage raises :class:`InputError` for bad input; the CLI turns it into one
line on stderr and exit status 2. Anything else is an internal failure (status 1).
"""

from __future__ import annotations

import json
import os
import pathlib


class InputError(Exception):
    """Bad user input: names the offending file (or option) and the problem."""

    def __init__(self, source: str | os.PathLike, problem: str):
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")


def read_json(path: str | os.PathLike, what: str):
    """The parsed JSON of input ``path``; an input error saying the ``what`` file does not
    exist, or the JSON is not valid."""

    path = pathlib.Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, f"{what} file does not exist") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid JSON: {exc}") from None


def require_file(path: str | os.PathLike) -> None:
    """An input error unless ``path`` is an existing, non-empty regular file."""

    path = pathlib.Path(path)
    if not path.exists():
        raise InputError(path, "file does not exist")
    if not path.is_file():
        raise InputError(path, "is not a file")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
