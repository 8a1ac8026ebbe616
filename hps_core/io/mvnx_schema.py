"""Validation of MVNX files against the product's XML Schema (``schema/mvnx.xsd``).

Xsens' own schema is not available offline, so ``schema/mvnx.xsd`` is written from real MVN
exports (MVNX 3) and from what :func:`hps_core.io.mvnx.write_mvnx` emits (MVNX 3 and 4): see
the comment at its top. The schema checks the structure (element order in ``<mvnx>``,
``<subject>`` and ``<frame>``, no unknown elements), required attributes and their types, and
that every channel holds finite numbers (``footContacts`` 0 or 1). Value counts per channel and
cross-checks between header and frames are :func:`hps_core.io.mvnx.read_mvnx`'s job.

Validation streams: the file is parsed with ``lxml.etree.iterparse`` with the schema attached,
so libxml2 validates while it parses, and each frame is dropped from the tree once it has ended.
For a valid file, memory stays at the header plus a frame, also for several hundred MB. libxml2
reports no line numbers while it validates that way, so for an invalid file a second pass loads
the whole document as one tree (several times the file's size in memory: acceptable for an
error path) and validates that, to name the line of the first error.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path

from lxml import etree

from hps_core.errors import InputError, require_file

SCHEMA_PATH = Path(__file__).parent / "schema" / "mvnx.xsd"
# With a schema attached, lxml words a parse error as "line 437: b'Premature end of data ...'".
_WRAPPED = re.compile(r"^line \d+: b(['\"])(.*)\1$", re.S)
_FRAME = "{http://www.xsens.com/mvn/mvnx}frame"
# Never fetch anything the file points at. Internal entities only: with a schema attached,
# lxml 6's iterparse with resolve_entities=False swallows the error of a truncated file.
_PARSER_OPTIONS = dict(resolve_entities="internal", no_network=True, load_dtd=False)


@functools.lru_cache(maxsize=1)
def mvnx_schema() -> etree.XMLSchema:
    """The MVNX schema (versions 3 and 4), parsed once and cached."""
    return etree.XMLSchema(etree.parse(str(SCHEMA_PATH)))


def _one_line(message: str) -> str:
    return " ".join(str(message).split())


def validate_mvnx(path: str | os.PathLike) -> None:
    """Check that the file at ``path`` is MVNX (version 3 or 4) that validates against
    :func:`mvnx_schema`.

    Returns None for a valid file. Raises :class:`~hps_core.errors.InputError` with source
    ``"{path}:{line}"`` and the schema's message for the first error (or the parser's, for XML
    that is not well-formed), and with source ``path`` for a file that is missing, empty or
    unreadable.
    """
    path = Path(path)
    require_file(path)
    schema = mvnx_schema()
    # lxml keeps one error log per thread, and an iterparse exception's log holds the earlier
    # parses' errors too: clear it, so the first error below is this file's.
    etree.clear_error_log()
    try:
        try:
            _stream(path, schema)
        except etree.XMLSyntaxError as exc:
            first = _first_error(exc)
            if first is None or first.domain != etree.ErrorDomains.SCHEMASV:
                line = (first.line if first is not None else 0) or exc.lineno or "?"
                message = first.message if first is not None else _WRAPPED.sub(r"\2", str(exc.msg))
                raise InputError(
                    f"{path}:{line}", f"is not well-formed XML (damaged or truncated?): {_one_line(message)}"
                ) from None
            # libxml2's validation while parsing reports no line: find it in the whole tree.
            _locate(path, schema)
            raise InputError(path, f"does not validate against the MVNX schema: {_one_line(exc.msg)}") from None
    except etree.LxmlError as exc:
        raise InputError(path, f"cannot be validated as MVNX: {_one_line(exc)}") from None
    except OSError as exc:
        raise InputError(path, f"cannot be read: {exc.strerror or exc}") from None


def _stream(path: Path, schema: etree.XMLSchema) -> None:
    """Parse with the schema attached, dropping each frame once the validator has seen it."""
    with open(path, "rb") as stream:
        for _, elem in etree.iterparse(stream, events=("end",), tag=_FRAME, schema=schema, **_PARSER_OPTIONS):
            elem.clear()
            parent = elem.getparent()
            if parent is not None:
                while elem.getprevious() is not None:
                    del parent[0]


def _locate(path: Path, schema: etree.XMLSchema) -> None:
    """Raise the InputError for the first schema error, with its line, from the whole tree."""
    etree.clear_error_log()
    try:
        tree = etree.parse(str(path), etree.XMLParser(**_PARSER_OPTIONS))
    except etree.XMLSyntaxError as exc:  # damage that the validator noticed before the parser
        first = _first_error(exc)
        line = (first.line if first is not None else 0) or exc.lineno or "?"
        message = first.message if first is not None else str(exc.msg)
        raise InputError(
            f"{path}:{line}", f"is not well-formed XML (damaged or truncated?): {_one_line(message)}"
        ) from None
    if schema.validate(tree):
        return
    for entry in schema.error_log:
        if entry.level >= etree.ErrorLevels.ERROR:
            raise InputError(
                f"{path}:{entry.line or '?'}", f"does not validate against the MVNX schema: {_one_line(entry.message)}"
            )


def _first_error(exc: etree.XMLSyntaxError):
    """The first error-level entry of the exception's log, or None."""
    for entry in getattr(exc, "error_log", None) or ():
        if entry.level >= etree.ErrorLevels.ERROR:
            return entry
    return None
