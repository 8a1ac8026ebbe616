"""The MVNX XML Schema (hps_core/io/schema/mvnx.xsd) and validate_mvnx."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from helpers import real_file
from lxml import etree

from hps_core.errors import InputError
from hps_core.io.mvnx import read_mvnx, write_mvnx
from hps_core.io.mvnx_schema import SCHEMA_PATH, mvnx_schema, validate_mvnx

MERI = "xsens_mvnx_full_body/Meri-020.mvnx"


@pytest.fixture(scope="module")
def recording():
    return read_mvnx(real_file(MERI))


@pytest.fixture
def v4_text(recording, tmp_path) -> str:
    """The real recording rewritten as MVNX 4, with v4's foot contacts and free accelerations."""
    rec = recording
    frames = rec.num_frames
    channels = dict(rec.channels)
    channels["footContacts"] = np.tile(np.array([True, False, False, True]), (frames, 1))
    channels["sensorFreeAcceleration"] = np.full((frames, len(rec.sensor_names), 3), 0.25)
    rec = type(rec)(**{**rec.__dict__, "channels": channels})
    path = tmp_path / "v4.mvnx"
    write_mvnx(path, rec, version="4")
    return path.read_text(encoding="utf-8")


def _line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


def _rejected(tmp_path: Path, text: str, line: int | None = None) -> InputError:
    path = tmp_path / "damaged.mvnx"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as info:
        validate_mvnx(path)
    source = info.value.source
    assert re.fullmatch(re.escape(str(path)) + r":\d+", source), source
    if line is not None:
        assert source == f"{path}:{line}", info.value
    return info.value


def test_schema_loads_and_is_cached():
    assert SCHEMA_PATH.is_file()
    schema = mvnx_schema()
    assert isinstance(schema, etree.XMLSchema)
    assert mvnx_schema() is schema


def test_the_real_mvn_export_validates():
    validate_mvnx(real_file(MERI))


@pytest.mark.parametrize("version", ["3", "4"])
def test_write_mvnx_output_validates(recording, tmp_path, version):
    path = tmp_path / f"v{version}.mvnx"
    write_mvnx(path, recording, version=version)
    text = path.read_text(encoding="utf-8")
    assert ("<pos_b>" in text) == (version == "4")
    if version == "4":
        assert 'index="" tc="00:00:00:00" ms="0" type="npose"' in text  # v4 calibration frames
    else:
        assert 'index="-3"' in text
    validate_mvnx(path)


def test_v4_with_foot_contacts_validates(v4_text, tmp_path):
    assert "<footContacts>1 0 0 1</footContacts>" in v4_text and "<sensorFreeAcceleration>" in v4_text
    path = tmp_path / "ok.mvnx"
    path.write_text(v4_text, encoding="utf-8")
    validate_mvnx(path)


def test_non_numeric_orientation_is_rejected(v4_text, tmp_path):
    needle = '<frame time="0" index="0"'
    at = v4_text.index(needle)
    start = v4_text.index("<orientation>", at) + len("<orientation>")
    text = v4_text[:start] + "abc " + v4_text[start:]
    error = _rejected(tmp_path, text, _line_of(v4_text, needle) + 1)
    assert "orientation" in error.problem and "abc" in error.problem


def test_nan_and_foot_contact_2_are_rejected(v4_text, tmp_path):
    first = v4_text.index('type="normal"')
    start = v4_text.index("<position>", first) + len("<position>")
    _rejected(tmp_path, v4_text[:start] + "NaN " + v4_text[start:])
    text = v4_text.replace("<footContacts>1 0 0 1", "<footContacts>2 0 0 1", 1)
    error = _rejected(tmp_path, text, _line_of(text, "<footContacts>2"))
    assert "footContacts" in error.problem


def test_missing_frame_rate_is_rejected(v4_text, tmp_path):
    text = re.sub(r' frameRate="[^"]*"', "", v4_text, count=1)
    error = _rejected(tmp_path, text, _line_of(text, "<subject "))
    assert "frameRate" in error.problem


def test_unknown_frame_type_is_rejected(v4_text, tmp_path):
    text = v4_text.replace('type="normal"', 'type="walking"', 1)
    error = _rejected(tmp_path, text, _line_of(text, 'type="walking"'))
    assert "walking" in error.problem


def test_channel_out_of_order_is_rejected(v4_text, tmp_path):
    first = v4_text.index('type="normal"')
    ori = re.compile(r"( *<orientation>[^<]*</orientation>\n)( *<position>[^<]*</position>\n)")
    match = ori.search(v4_text, first)
    text = v4_text[: match.start()] + match.group(2) + match.group(1) + v4_text[match.end() :]
    error = _rejected(tmp_path, text, _line_of(v4_text, '<frame time="0" index="0"') + 2)
    assert "orientation" in error.problem


def test_unknown_channel_is_rejected(v4_text, tmp_path):
    at = v4_text.index("<centerOfMass>")
    text = v4_text[:at] + "<temperature>21.5</temperature>" + v4_text[at:]
    error = _rejected(tmp_path, text, _line_of(text, "<temperature>"))
    assert "temperature" in error.problem


def test_segment_without_label_is_rejected(v4_text, tmp_path):
    text = v4_text.replace('<segment label="L5" id="2">', '<segment id="2">', 1)
    error = _rejected(tmp_path, text, _line_of(text, '<segment id="2">'))
    assert "label" in error.problem


@pytest.mark.parametrize(
    "damage",
    [
        ("<pos_b>", "<pos_x>"),  # neither pos_s nor pos_b
        ('version="4">', 'version="7">'),  # unknown MVNX version
        (' segmentCount="23"', ""),  # subject without segmentCount
        ("<sensors>", "<sensorz>"),  # header element renamed
    ],
)
def test_other_structural_damage_is_rejected(v4_text, tmp_path, damage):
    old, new = damage
    assert old in v4_text
    text = v4_text.replace(old, new, 1)
    if old == "<sensors>":
        text = text.replace("</sensors>", "</sensorz>", 1)
    _rejected(tmp_path, text)


def test_point_with_two_values_is_rejected(v4_text, tmp_path):
    text = re.sub(r"<pos_b>(\S+) (\S+) (\S+)</pos_b>", r"<pos_b>\1 \2</pos_b>", v4_text, count=1)
    _rejected(tmp_path, text, _line_of(text, "<pos_b>"))


def test_truncated_file_names_the_line(v4_text, tmp_path):
    cut = v4_text.index("<pos_b>", 5000) + 10
    error = _rejected(tmp_path, v4_text[:cut], v4_text[:cut].count("\n") + 1)
    assert "well-formed" in error.problem


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        validate_mvnx(tmp_path / "nope.mvnx")
    empty = tmp_path / "empty.mvnx"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        validate_mvnx(empty)
