"""Lines of whitespace-separated numbers, one row per line: the motion block of a
BVH file and the HPS ``*_pose.txt`` / ``*_trans.txt`` files.

Parsing is vectorized over the whole block: the values per line are counted on
the raw bytes with numpy, and every number is converted in one call. Only when
that fails does a slow pass walk the lines to name the offending one, so a
well-formed file of any length costs no Python loop over its rows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hps_core.errors import InputError

# Exactly the bytes that bytes.split() splits on, so that the per-line counts
# below and the token list agree.
_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[list(b" \t\n\r\x0b\x0c")] = True


def read_input_bytes(path: str | Path) -> bytes:
    """The bytes of an input file; an input error naming it when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "is not a file" if path.exists() else "file does not exist")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot be read: {exc.strerror or exc}") from None


def parse_rows(
    block: bytes, width: int, path: Path, first_line: int = 1, row_name: str = "frame", width_note: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """Parse ``block`` into rows of ``width`` finite numbers.

    Blank lines are skipped. Row ``i`` (0-based, counting only non-blank lines)
    is called ``f"{row_name} {i}"`` in errors; ``width_note`` is appended to the
    expected count, e.g. " (31 joints)".

    Returns ``values`` (N, width) float64 and ``lines`` (N,) int64, the 1-based
    file line of each row (``first_line`` is the line ``block`` starts on).
    Raises InputError with source ``"{path}:{line}"`` for a row with the wrong
    number of values, a value that is not a number, or a non-finite value.
    """
    if b"\x00" in block:
        # numpy's bytes-to-float conversion drops trailing NULs, which would
        # silently accept a corrupted token.
        line = first_line + block.count(b"\n", 0, block.index(b"\x00"))
        raise InputError(f"{path}:{line}", "contains a NUL byte")
    raw = np.frombuffer(block, dtype=np.uint8)
    space = _WHITESPACE[raw]
    starts = ~space
    starts[1:] &= space[:-1]
    newline = raw == ord("\n")
    line_of_byte = np.cumsum(newline)  # a token never starts on a newline byte
    counts = np.bincount(line_of_byte[starts], minlength=int(newline.sum()) + 1)
    rows = np.flatnonzero(counts)
    lines = rows.astype(np.int64) + first_line
    per_row = counts[rows]
    wrong = np.flatnonzero(per_row != width)
    if wrong.size:
        i = int(wrong[0])
        raise InputError(f"{path}:{lines[i]}", f"{row_name} {i} has {per_row[i]} values, expected {width}{width_note}")

    tokens = block.split()
    try:
        values = np.array(tokens, dtype=np.bytes_).astype(np.float64)
    except ValueError:
        _raise_first_non_number(block, first_line, path, row_name)
        # numpy refused a token that Python's float() accepts: still bad input.
        raise InputError(path, "contains a value that is not a number") from None
    values = values.reshape(len(rows), width)
    finite = np.isfinite(values)
    if not finite.all():
        i, k = np.argwhere(~finite)[0]
        raise InputError(
            f"{path}:{lines[i]}", f"{row_name} {i} value {k} is {tokens[i * width + k].decode('latin-1')!r}, not finite"
        )
    return values, lines


def _raise_first_non_number(block: bytes, first_line: int, path: Path, row_name: str) -> None:
    row = 0
    for n, line in enumerate(block.split(b"\n")):
        tokens = line.split()
        if not tokens:
            continue
        for token in tokens:
            try:
                float(token)
            except ValueError:
                shown = token.decode("utf-8", errors="replace")
                raise InputError(f"{path}:{first_line + n}", f"{row_name} {row}: {shown!r} is not a number") from None
        row += 1


def format_rows(values: np.ndarray) -> str:
    """``values`` (N, W) as text, one row per line, each number in the shortest
    form that reads back to the same float64 (Python's repr)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return ""
    # tolist() gives Python floats, whose repr is the shortest exact form.
    text = np.array(list(map(repr, values.ravel().tolist())), dtype=object).reshape(values.shape)
    return "\n".join(map(" ".join, text.tolist())) + "\n"
