import json
import re
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, real_file
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hps_core.errors import InputError
from hps_core.io.mvnx import (
    LEG_SEGMENTS,
    MvnxRecording,
    _numbers,
    _parse_fixed_point,
    _strict_numbers,
    format_mvnx_summary,
    infer_configuration,
    read_mvnx,
    summarize_mvnx,
    write_mvnx,
)

MERI = "xsens_mvnx_full_body/Meri-020.mvnx"

SEGMENTS = [
    "Pelvis",
    "L5",
    "L3",
    "T12",
    "T8",
    "Neck",
    "Head",
    "RightShoulder",
    "RightUpperArm",
    "RightForeArm",
    "RightHand",
    "LeftShoulder",
    "LeftUpperArm",
    "LeftForeArm",
    "LeftHand",
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "RightToe",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
    "LeftToe",
]
SHAPES = {  # channel -> shape per frame in the real file
    "orientation": (23, 4),
    "position": (23, 3),
    "velocity": (23, 3),
    "acceleration": (23, 3),
    "angularVelocity": (23, 3),
    "angularAcceleration": (23, 3),
    "sensorAcceleration": (17, 3),
    "sensorAngularVelocity": (17, 3),
    "sensorMagneticField": (17, 3),
    "sensorOrientation": (17, 4),
    "jointAngle": (22, 3),
    "jointAngleXZY": (22, 3),
    "centerOfMass": (3,),
}


@pytest.fixture(scope="module")
def meri_path() -> Path:
    return real_file(MERI)


@pytest.fixture(scope="module")
def meri(meri_path) -> MvnxRecording:
    return read_mvnx(meri_path)


@pytest.fixture(scope="module")
def meri_text(meri_path) -> str:
    return meri_path.read_text(encoding="utf-8")


def assert_same_recording(a: MvnxRecording, b: MvnxRecording) -> None:
    assert a.segment_names == b.segment_names
    assert a.sensor_names == b.sensor_names
    assert a.joint_names == b.joint_names
    assert a.frame_rate == b.frame_rate
    assert a.configuration == b.configuration
    assert a.points.keys() == b.points.keys()
    for seg in a.points:
        assert a.points[seg].keys() == b.points[seg].keys()
        for label in a.points[seg]:
            np.testing.assert_array_equal(a.points[seg][label], b.points[seg][label])
    assert list(a.calibration) == list(b.calibration)
    for kind in a.calibration:
        np.testing.assert_array_equal(a.calibration[kind].orientation, b.calibration[kind].orientation)
        np.testing.assert_array_equal(a.calibration[kind].position, b.calibration[kind].position)
    np.testing.assert_array_equal(a.time_ms, b.time_ms)
    np.testing.assert_array_equal(a.index, b.index)
    assert a.timecode == b.timecode
    np.testing.assert_array_equal(a.ms, b.ms)
    assert set(a.channels) == set(b.channels)  # the writer puts them in MVN's order
    for name in a.channels:
        assert a.channels[name].dtype == b.channels[name].dtype, name
        np.testing.assert_array_equal(a.channels[name], b.channels[name], err_msg=name)
    assert a.joint_connectors == b.joint_connectors
    assert a.subject_attributes.get("label") == b.subject_attributes.get("label")


# --------------------------------------------------------------------------- the real file


def test_real_file_header(meri):
    assert meri.version == "3"
    assert meri.mvn_version == "4.2.4"
    assert meri.configuration == "FullBody"  # inferred: version 3 has no configuration attribute
    assert meri.frame_rate == 240.0
    assert meri.segment_names == SEGMENTS
    assert len(meri.sensor_names) == 17 and meri.sensor_names[:3] == ["Pelvis", "T8", "Head"]
    assert len(meri.joint_names) == 22 and meri.joint_names[0] == "jL5S1" and meri.joint_names[-1] == "jLeftBallFoot"
    assert meri.joint_connectors["jRightHip"] == ("Pelvis/jRightHip", "RightUpperLeg/jRightHip")
    np.testing.assert_array_equal(meri.points["Pelvis"]["jLeftHip"], [0.000037, 0.079215, 0.000367])
    assert list(meri.points["Pelvis"])[:3] == ["pHipOrigin", "jL5S1", "jRightHip"]
    assert meri.comment == "Bowing arm"
    assert meri.segment("Pelvis") == 0 and meri.segment("LeftToe") == 22
    with pytest.raises(InputError, match="has no segment 'Hips'"):
        meri.segment("Hips")


def test_real_file_frames(meri):
    assert meri.num_frames == 4
    np.testing.assert_array_equal(meri.time_ms, [0, 4, 8, 12])
    assert meri.time_ms.dtype == np.float64 and meri.index.dtype == np.int64
    np.testing.assert_array_equal(meri.index, [0, 1, 2, 3])
    assert meri.timecode == ["15:59:46:065", "15:59:46:066", "15:59:46:067", "15:59:46:068"]
    np.testing.assert_array_equal(meri.ms, 1478188786272 + np.array([0, 4, 8, 12]))
    assert {k: v.shape[1:] for k, v in meri.channels.items()} == SHAPES
    assert all(v.shape[0] == 4 for v in meri.channels.values())
    assert meri.available_channels == list(SHAPES)
    pelvis = meri.segment("Pelvis")
    np.testing.assert_array_equal(meri.channels["orientation"][0, pelvis], [0.997286, 0.000878, -0.073481, 0.004489])
    np.testing.assert_array_equal(meri.channels["position"][0, pelvis], [0.212895, 0.092919, 0.930272])
    np.testing.assert_array_equal(meri.channels["centerOfMass"][3], [0.216399, 0.092048, 0.967295])
    np.testing.assert_array_equal(meri.channels["sensorAcceleration"][0, 0], [-9.026212, 0.558642, 3.671129])


def test_real_file_calibration(meri):
    assert set(meri.calibration) == {"npose", "tpose"}
    npose = meri.calibration["npose"]
    assert npose.type == "npose"
    # In the N-pose the arms hang down: every segment is at identity except the arms, the upper
    # arms turned 90 degrees about the forward axis and the forearms and hands as well about Z.
    arms = {
        "RightUpperArm": [0.707107, -0.707107, 0, 0],
        "RightForeArm": [0.5, -0.5, 0.5, 0.5],
        "RightHand": [0.5, -0.5, 0.5, 0.5],
        "LeftUpperArm": [0.707107, 0.707107, 0, 0],
        "LeftForeArm": [0.5, 0.5, 0.5, -0.5],
        "LeftHand": [0.5, 0.5, 0.5, -0.5],
    }
    expected = np.array([arms.get(s, [1.0, 0, 0, 0]) for s in SEGMENTS])
    np.testing.assert_array_equal(npose.orientation, expected)
    np.testing.assert_array_equal(npose.position[0], [0.0, 0.0, 0.915696])
    tpose = meri.calibration["tpose"]
    assert tpose.orientation.shape == (23, 4) and tpose.position.shape == (23, 3)
    np.testing.assert_array_equal(tpose.orientation[0], [0.998708, 0.0, -0.050823, -0.0])


def test_channels_restriction_gives_only_those_and_the_same_values(meri, meri_path):
    part = read_mvnx(meri_path, channels=["orientation", "position", "footContacts"])
    assert list(part.channels) == ["orientation", "position"]  # footContacts is not in a v3 file
    for name in part.channels:
        np.testing.assert_array_equal(part.channels[name], meri.channels[name])
    assert part.available_channels == meri.available_channels
    assert set(part.calibration) == {"npose", "tpose"}  # calibration is read whatever is asked for
    np.testing.assert_array_equal(part.calibration["tpose"].position, meri.calibration["tpose"].position)
    np.testing.assert_array_equal(part.time_ms, meri.time_ms)
    none = read_mvnx(meri_path, channels=())
    assert none.channels == {} and none.num_frames == 4
    with pytest.raises(TypeError):
        read_mvnx(meri_path, channels="orientation")


def test_summary(meri_path):
    summary = summarize_mvnx(meri_path)
    assert summary == {
        "file": str(meri_path),
        "format": "MVNX",
        "version": "3",
        "mvn_version": "4.2.4",
        "configuration": "FullBody",
        "frame_rate": 240.0,
        "frames": 4,
        "duration_s": 4 / 240,
        "segments": 23,
        "segment_names": SEGMENTS,
        "sensors": 17,
        "joints": 22,
        "channels": list(SHAPES),
        "calibration": ["npose", "tpose"],
        "foot_contacts": False,
    }
    json.dumps(summary)  # what `hps inspect --json` prints
    text = format_mvnx_summary(summary)
    assert text.splitlines()[0] == str(meri_path)
    assert "MVNX version 3, MVN 4.2.4 (FullBody)" in text
    assert "4 at 240 Hz (0.017 s)" in text
    assert "foot contacts: no" in text


# --------------------------------------------------------------------------- writing


@pytest.mark.parametrize("version", ["3", "4"])
def test_round_trip(meri, tmp_path, version):
    out = tmp_path / f"meri_v{version}.mvnx"
    write_mvnx(out, meri, version=version)
    back = read_mvnx(out)
    assert back.version == version
    assert back.mvn_version == "4.2.4"
    assert_same_recording(meri, back)
    text = out.read_text(encoding="utf-8")
    assert ("<pos_b>" in text) == (version == "4") and ("<pos_s>" in text) == (version == "3")
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no temporary file left beside it


def test_v3_output_matches_the_mvn_export(meri, meri_text, tmp_path):
    """Written as version 3, every frame reads like MVN's own export, line for line."""
    out = tmp_path / "meri.mvnx"
    write_mvnx(out, meri, version="3")

    def frames(text):
        start, end = text.index("<frames"), text.index("</frames>")
        return [line.strip() for line in text[start:end].splitlines()]

    assert frames(out.read_text(encoding="utf-8")) == frames(meri_text)


def upper_body(rec: MvnxRecording) -> MvnxRecording:
    """The real recording cut down to an upper-body suit: no leg segments, sensors or joints."""
    legs = set(LEG_SEGMENTS)
    seg = [i for i, s in enumerate(rec.segment_names) if s not in legs]
    sen = [i for i, s in enumerate(rec.sensor_names) if s not in legs]
    joi = [
        i
        for i, j in enumerate(rec.joint_names)
        if not any(
            j.startswith(f"j{side}{part}")
            for side in ("Left", "Right")
            for part in ("Hip", "Knee", "Ankle", "BallFoot")
        )
    ]
    pick = {"segments": seg, "sensors": sen, "joints": joi}
    groups = {
        name: ("segments" if shape[0] == 23 else "sensors" if shape[0] == 17 else "joints")
        for name, shape in SHAPES.items()
        if len(shape) == 2
    }
    channels = {name: (v[:, pick[groups[name]]] if name in groups else v) for name, v in rec.channels.items()}
    calibration = {
        k: replace(p, orientation=p.orientation[seg], position=p.position[seg]) for k, p in rec.calibration.items()
    }
    segments = [rec.segment_names[i] for i in seg]
    return replace(
        rec,
        configuration="UpperBody",
        segment_names=segments,
        sensor_names=[rec.sensor_names[i] for i in sen],
        joint_names=[rec.joint_names[i] for i in joi],
        points={s: rec.points[s] for s in segments},
        calibration=calibration,
        channels=channels,
        joint_connectors={j: c for j, c in rec.joint_connectors.items() if j in {rec.joint_names[i] for i in joi}},
    )


def test_upper_body_v4(meri, tmp_path):
    rec = upper_body(meri)
    out = tmp_path / "upper.mvnx"
    write_mvnx(out, rec, version="4")
    back = read_mvnx(out)
    assert back.version == "4"
    assert back.configuration == "UpperBody"
    assert back.segment_names == SEGMENTS[:15]
    assert len(back.sensor_names) == 11 and len(back.joint_names) == 14
    assert back.channels["orientation"].shape == (4, 15, 4)
    assert back.channels["sensorOrientation"].shape == (4, 11, 4)
    assert back.channels["jointAngle"].shape == (4, 14, 3)
    assert "footContacts" not in back.channels
    assert_same_recording(rec, back)
    summary = summarize_mvnx(out)
    assert summary["configuration"] == "UpperBody" and summary["segments"] == 15 and not summary["foot_contacts"]
    assert infer_configuration(back.segment_names) == "UpperBody"
    assert infer_configuration(SEGMENTS) == "FullBody"


def test_full_body_v4_with_foot_contacts(meri, tmp_path):
    rng = np.random.default_rng(7)
    contacts = rng.random((4, 4)) < 0.5
    channels = dict(meri.channels)
    channels["footContacts"] = contacts
    channels["sensorFreeAcceleration"] = np.round(rng.normal(size=(4, 17, 3)), 6)
    # MVN 2019+ writes the centre of mass with its velocity and acceleration: 9 values.
    channels["centerOfMass"] = np.round(rng.normal(size=(4, 9)), 6)
    rec = replace(
        meri,
        channels=channels,
        configuration="FullBody",
        subject_attributes={**meri.subject_attributes, "recDateMSecsSinceEpoch": "1478188786272"},
    )
    out = tmp_path / "full.mvnx"
    write_mvnx(out, rec, version="4")
    text = out.read_text(encoding="utf-8")
    first = "".join("1" if c else "0" for c in contacts[0])
    assert f"<footContacts>{' '.join(first)}</footContacts>" in text
    assert 'configuration="FullBody"' in text
    assert '<contactDefinition label="LeftFoot_Heel" index="0"/>' in text
    back = read_mvnx(out)
    assert back.configuration == "FullBody"
    assert back.channels["footContacts"].dtype == bool
    np.testing.assert_array_equal(back.channels["footContacts"], contacts)
    assert back.channels["centerOfMass"].shape == (4, 9)
    assert back.foot_contact_names == ["LeftFoot_Heel", "LeftFoot_Toe", "RightFoot_Heel", "RightFoot_Toe"]
    assert_same_recording(rec, back)
    # MVN's channel order within a frame, foot contacts after the segment kinematics.
    first_frame = text.index('type="normal"')
    names = re.findall(r"<(\w+)>", text[first_frame : text.index("</frame>", first_frame)])
    assert names[names.index("angularAcceleration") + 1 :][:2] == ["footContacts", "sensorFreeAcceleration"]
    assert summarize_mvnx(out)["foot_contacts"] is True


def test_synthetic_recording_gets_timecodes_and_stamps(meri, tmp_path):
    frames = 300
    rate = 60.0
    time_ms = np.floor(np.arange(frames) * 1000 / rate)
    channels = {
        "orientation": np.tile(meri.channels["orientation"][:1], (frames, 1, 1)),
        "position": np.tile(meri.channels["position"][:1], (frames, 1, 1)),
    }
    rec = replace(
        meri,
        frame_rate=rate,
        time_ms=time_ms,
        index=np.arange(frames),
        timecode=[""] * frames,
        ms=None,
        channels=channels,
        subject_attributes={"recDateMSecsSinceEpoch": "1000"},
    )
    out = tmp_path / "synthetic.mvnx"
    write_mvnx(out, rec)
    back = read_mvnx(out)
    assert back.timecode[0] == "00:00:00:00" and back.timecode[61] == "00:00:01:01"
    np.testing.assert_array_equal(back.ms, 1000 + time_ms.astype(np.int64))
    np.testing.assert_array_equal(back.channels["orientation"], channels["orientation"])
    assert back.frame_rate == 60.0


def test_writer_refuses_inconsistent_recordings(meri, tmp_path):
    out = tmp_path / "bad.mvnx"
    bad = replace(meri, channels={**meri.channels, "orientation": meri.channels["orientation"][:, :22]})
    with pytest.raises(ValueError, match="orientation"):
        write_mvnx(out, bad)
    with pytest.raises(ValueError, match="version"):
        write_mvnx(out, meri, version="5")
    velocity = meri.channels["velocity"].copy()
    velocity[2, 5, 1] = np.nan
    with pytest.raises(ValueError, match="'velocity' has values that are not finite"):
        write_mvnx(out, replace(meri, channels={**meri.channels, "velocity": velocity}))
    assert not out.exists() and list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- bad input


def write(tmp_path: Path, text: str | bytes, name: str = "bad.mvnx") -> Path:
    path = tmp_path / name
    if isinstance(text, str):
        text = text.encode("utf-8")
    path.write_bytes(text)
    return path


def line_of(text: str, needle: str, start: int = 0) -> int:
    return text.count("\n", 0, text.index(needle, start)) + 1


def last_frame(text: str) -> int:
    return text.index('<frame time="12" index="3"')


def test_missing_empty_and_directory(tmp_path):
    with pytest.raises(InputError, match="does not exist") as err:
        read_mvnx(tmp_path / "nope.mvnx")
    assert err.value.source == str(tmp_path / "nope.mvnx")
    with pytest.raises(InputError, match="file is empty"):
        read_mvnx(write(tmp_path, ""))
    with pytest.raises(InputError, match="is not a file"):
        read_mvnx(tmp_path)


def test_not_xml(tmp_path):
    path = write(tmp_path, "HIERARCHY\nROOT Hips\n")
    with pytest.raises(InputError, match="not well-formed XML") as err:
        read_mvnx(path)
    assert err.value.source == f"{path}:1"


def test_truncated_file_names_the_line(meri_text, tmp_path):
    cut = last_frame(meri_text) + 300
    path = write(tmp_path, meri_text[:cut])
    with pytest.raises(InputError, match="not well-formed XML") as err:
        read_mvnx(path)
    assert err.value.source == f"{path}:{meri_text.count(chr(10), 0, cut) + 1}"


def test_wrong_root_and_namespace(meri_text, tmp_path):
    with pytest.raises(InputError, match=r"the root element is <svg>, not <mvnx>") as err:
        read_mvnx(write(tmp_path, '<?xml version="1.0"?>\n<svg xmlns="http://www.w3.org/2000/svg"/>\n'))
    assert err.value.source.endswith(":2")
    no_ns = meri_text.replace(' xmlns="http://www.xsens.com/mvn/mvnx"', "")
    with pytest.raises(InputError, match="not in the MVNX namespace") as err:
        read_mvnx(write(tmp_path, no_ns))
    assert err.value.source.endswith(f":{no_ns.count(chr(10), 0, no_ns.rindex('<mvnx xmlns:xsi')) + 1}")


def test_missing_or_bad_frame_rate(meri_text, tmp_path):
    line = line_of(meri_text, "<subject ")
    for attr, problem in (
        ('frameRate="240" ', "no frameRate attribute"),
        ('frameRate="fast" ', "frameRate 'fast' is not a number"),
        ('frameRate="0" ', "frameRate '0' is not a positive frame rate"),
    ):
        text = meri_text.replace('frameRate="240" ', "" if "no " in problem else attr, 1)
        path = write(tmp_path, text)
        with pytest.raises(InputError) as err:
            read_mvnx(path)
        assert err.value.source == f"{path}:{line}" and problem in err.value.problem


def replace_in_last_frame(text: str, old: str, new: str) -> str:
    start = last_frame(text)
    at = text.index(old, start)
    return text[:at] + new + text[at + len(old) :]


def test_wrong_count_names_element_frame_and_layout(meri_text, tmp_path):
    start = last_frame(meri_text)
    at = meri_text.index("<orientation>", start) + len("<orientation>")
    text = meri_text[:at] + meri_text[at:].split(" ", 1)[1]  # drop the first value
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        read_mvnx(path)
    assert err.value.source == f"{path}:{line_of(meri_text, '<orientation>', start)}"
    assert err.value.problem == "<orientation> of frame index 3 has 91 values, expected 92 (23 segments x 4)"
    # The same damage in a channel that is not asked for goes unread.
    assert read_mvnx(path, channels=["position"]).num_frames == 4


def test_non_numeric_value(meri_text, tmp_path):
    start = last_frame(meri_text)
    text = replace_in_last_frame(meri_text, "<velocity>0.000090", "<velocity>0.0x0090")
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        read_mvnx(path)
    assert err.value.source == f"{path}:{line_of(meri_text, '<velocity>', start)}"
    assert err.value.problem == "<velocity> of frame index 3 has a value that is not a number: '0.0x0090'"


def test_non_finite_value(meri_text, tmp_path):
    text = replace_in_last_frame(meri_text, "<position>0.212899", "<position>nan")
    with pytest.raises(InputError, match=r"<position> of frame index 3 value 0 is nan, not finite"):
        read_mvnx(write(tmp_path, text))


def test_whitespace_only_channel(meri_text, tmp_path):
    start = last_frame(meri_text)
    at = meri_text.index("<centerOfMass>", start) + len("<centerOfMass>")
    end = meri_text.index("</centerOfMass>", at)
    text = meri_text[:at] + " " + meri_text[end:]
    with pytest.raises(InputError, match=r"<centerOfMass> of frame index 3 has 0 values, expected 3"):
        read_mvnx(write(tmp_path, text))


def test_channels_must_agree_across_frames(meri_text, tmp_path):
    start = last_frame(meri_text)
    line = "                <centerOfMass>0.216399 0.092048 0.967295</centerOfMass>\n"
    assert line in meri_text[start:]
    missing = meri_text[:start] + meri_text[start:].replace(line, "", 1)
    with pytest.raises(InputError, match=r"frame index 3 has no <centerOfMass>, which the first frame has"):
        read_mvnx(write(tmp_path, missing))
    twice = meri_text[:start] + meri_text[start:].replace(line, line + line, 1)
    with pytest.raises(InputError, match=r"frame index 3 has a second <centerOfMass>"):
        read_mvnx(write(tmp_path, twice))
    extra = meri_text[:start] + meri_text[start:].replace(line, line + "<extra>1</extra>\n", 1)
    with pytest.raises(InputError, match=r"frame index 3 has <extra>, which the first frame lacks"):
        read_mvnx(write(tmp_path, extra))


def test_frames_before_segments(meri_text, tmp_path):
    seg_start = meri_text.index("        <segments>")
    frames_start = meri_text.index("        <frames")
    frames_end = meri_text.index("</frames>") + len("</frames>\n")
    text = (
        meri_text[:seg_start]
        + meri_text[frames_start:frames_end]
        + meri_text[seg_start:frames_start]
        + meri_text[frames_end:]
    )
    path = write(tmp_path, text)
    with pytest.raises(InputError, match="comes before <segments>") as err:
        read_mvnx(path)
    assert err.value.source == f"{path}:{line_of(text, '<frame ')}"


def test_bad_frame_attributes_and_counts(meri_text, tmp_path):
    start = last_frame(meri_text)
    text = meri_text[:start] + meri_text[start:].replace('time="12"', 'time="twelve"', 1)
    with pytest.raises(InputError, match="<frame> time 'twelve' is not a number"):
        read_mvnx(write(tmp_path, text))
    text = meri_text[:start] + meri_text[start:].replace('index="3"', 'index="99999999999999999999"', 1)
    with pytest.raises(InputError, match="index '99999999999999999999' is out of range"):
        read_mvnx(write(tmp_path, text))
    text = meri_text[:start] + meri_text[start:].replace(' type="normal"', "", 1)
    with pytest.raises(InputError, match="<frame> has no type attribute"):
        read_mvnx(write(tmp_path, text))
    text = meri_text.replace('<frames segmentCount="23"', '<frames segmentCount="22"')
    with pytest.raises(InputError, match="segmentCount='22' but the header lists 23"):
        read_mvnx(write(tmp_path, text))


def test_bad_calibration_frame(meri_text, tmp_path):
    at = meri_text.index('type="tpose"')
    cut = meri_text.index("<position>", at) + len("<position>")
    text = meri_text[:cut] + meri_text[cut:].split(" ", 3)[3]
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        read_mvnx(path)
    assert err.value.problem == "<position> of the tpose calibration frame has 66 values, expected 69"
    assert err.value.source == f"{path}:{line_of(meri_text, '<position>', at)}"


def test_no_normal_frames_reads_as_zero_frames(meri_text, tmp_path):
    start = meri_text.index('<frame time="0" index="0"')
    end = meri_text.index("        </frames>")
    path = write(tmp_path, meri_text[:start] + meri_text[end:])
    rec = read_mvnx(path)
    assert rec.num_frames == 0 and rec.channels == {} and rec.time_ms.shape == (0,)
    assert set(rec.calibration) == {"npose", "tpose"}
    summary = summarize_mvnx(path)
    assert summary["frames"] == 0 and summary["duration_s"] == 0 and summary["channels"] == []
    assert "0 at 240 Hz" in format_mvnx_summary(summary)


def test_no_segments(tmp_path):
    text = '<mvnx xmlns="http://www.xsens.com/mvn/mvnx" version="4"><subject frameRate="60"/></mvnx>'
    with pytest.raises(InputError, match="has no <subject> with <segments>"):
        read_mvnx(write(tmp_path, text))


# --------------------------------------------------------------------------- number conversion


def reference_rows(texts: list[str], size: int) -> np.ndarray | None:
    """What numpy.fromstring makes of each text, or None when one is not ``size`` numbers."""
    rows = []
    with _strict_numbers():
        for text in texts:
            try:
                row = _numbers(text)
            except ValueError:
                return None
            if row.size != size:
                return None
            rows.append(row)
    return np.array(rows)


@settings(max_examples=200, deadline=None, database=None)
@given(st.data())
def test_block_conversion_is_exact_or_declines(data):
    n, size = data.draw(st.integers(1, 6)), data.draw(st.integers(1, 8))
    decimals = data.draw(st.integers(1, 9))
    values = data.draw(st.lists(st.floats(-1e5, 1e5), min_size=n * size, max_size=n * size))
    texts = [" ".join(f"{v:.{decimals}f}" for v in values[i * size : (i + 1) * size]) for i in range(n)]
    got = _parse_fixed_point(texts, size)
    want = reference_rows(texts, size)
    assert got is not None  # MVN's layout: the fast path must take it
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))  # -0.000000 stays negative zero
    # Damage one character: the fast path either declines or agrees with numpy exactly.
    i = data.draw(st.integers(0, n - 1))
    if texts[i]:
        at = data.draw(st.integers(0, len(texts[i]) - 1))
        texts[i] = (
            texts[i][:at] + data.draw(st.sampled_from(list("0123456789.- e,\t+") + ["", "  "])) + texts[i][at + 1 :]
        )
        got = _parse_fixed_point(texts, size)
        if got is not None:
            want = reference_rows(texts, size)
            assert want is not None
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


def test_other_number_layouts_read_the_same(meri, meri_text, tmp_path):
    """Exponents, tabs and line breaks are not MVN's layout; the slow path reads them alike."""

    def relayout(match):
        values = np.fromstring(match.group(2), sep=" ")
        return f"<{match.group(1)}>\n\t" + "\t ".join(f"{v:.10e}" for v in values) + f"\n</{match.group(1)}>"

    text = re.sub(r"<(orientation|velocity)>([^<]*)</\1>", relayout, meri_text)
    assert "e-01" in text
    back = read_mvnx(write(tmp_path, text))
    for name in meri.channels:
        np.testing.assert_array_equal(back.channels[name], meri.channels[name])
    np.testing.assert_array_equal(back.calibration["tpose"].orientation, meri.calibration["tpose"].orientation)


# --------------------------------------------------------------------------- fuzzing

GARBAGE = [
    "abc",
    "",
    " ",
    "1e999",
    "nan",
    "-",
    "1.2.3",
    "0x10",
    "\u0663",
    "9" * 40,
    "1,5",
    "&amp;",
    "<",
    "]]>",
    "&#0;",
    "\u00a0",
    "1_0",
    "-inf",
    "99999999999999999999999",
]


def mutate(data: bytes, draw) -> bytes:
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["truncate", "flip", "delete", "insert", "number", "number", "number"]))
        if not data:
            break
        at = draw(st.integers(0, len(data) - 1))
        if kind == "truncate":
            data = data[:at]
        elif kind == "flip":
            data = data[:at] + bytes([draw(st.integers(0, 255))]) + data[at + 1 :]
        elif kind == "delete":
            data = data[:at] + data[at + draw(st.integers(1, 64)) :]
        elif kind == "insert":
            data = data[:at] + draw(st.binary(min_size=1, max_size=16)) + data[at:]
        else:
            spans = [m.span() for m in re.finditer(rb"-?\d+(?:\.\d+)?", data)]
            if spans:
                a, b = spans[draw(st.integers(0, len(spans) - 1))]
                data = data[:a] + draw(st.sampled_from(GARBAGE)).encode("utf-8") + data[b:]
    return data


@settings(
    max_examples=150,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(st.data())
def test_fuzz_damaged_files_raise_input_error_only(data):
    original = real_file(MERI).read_bytes()
    damaged = mutate(original, data.draw)
    channels = data.draw(st.sampled_from([None, ("orientation", "position"), ()]))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "damaged.mvnx"
        path.write_bytes(damaged)
        try:
            rec = read_mvnx(path, channels=channels)
        except InputError as exc:
            assert exc.source.startswith(str(path))
        else:
            assert isinstance(rec, MvnxRecording)
            for values in rec.channels.values():
                assert values.shape[0] == rec.num_frames


# --------------------------------------------------------------------------- a long file

# The peak resident memory of a fresh process, from Linux's VmHWM: getrusage's ru_maxrss would
# carry over the high-water mark of the (large) test process that forked it.
MEMORY_PROBE = """
import sys
from hps_core.io.mvnx import read_mvnx

def peak():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith("VmHWM:"))

before = peak()
rec = read_mvnx(sys.argv[1], channels=["orientation", "position"])
after = peak()
out = sum(v.nbytes for v in rec.channels.values())
print(rec.num_frames, after - before, out, float(rec.channels["position"][-1, 0, 2]))
"""


def tile_frames(text: str, frames: int) -> str:
    """The real file with its four normal frames repeated to ``frames``, renumbered."""
    start = text.index('            <frame time="0" index="0"')
    end = text.index("        </frames>")
    blocks = re.findall(r'            <frame [^>]*type="normal">\n(.*?)            </frame>\n', text[start:end], re.S)
    assert len(blocks) == 4
    body = "".join(
        f'            <frame time="{i * 1000 // 240}" index="{i}" tc="00:00:00:000" ms="{i}" type="normal">\n'
        f"{blocks[i % 4]}            </frame>\n"
        for i in range(frames)
    )
    return text[:start] + body + text[end:]


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux's /proc to measure peak memory")
def test_long_file_streams_in_bounded_memory(meri, meri_text, tmp_path):
    frames = 12_000  # about 100 MB of XML
    path = write(tmp_path, tile_frames(meri_text, frames), "long.mvnx")
    size = path.stat().st_size
    assert size > 95e6
    run = subprocess.run(
        [sys.executable, "-c", MEMORY_PROBE, str(path)], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert run.returncode == 0, run.stderr
    count, grown, output, last_z = run.stdout.split()
    assert int(count) == frames
    assert float(last_z) == meri.channels["position"][(frames - 1) % 4, 0, 2]
    # Holding the document would cost several times its size; streaming costs the output
    # arrays (15 MB here) and a block of frames.
    assert int(grown) < int(output) + 40e6, (
        f"peak memory grew by {int(grown) / 1e6:.0f} MB for a {size / 1e6:.0f} MB file"
    )
    full = read_mvnx(path, channels=["orientation"])
    np.testing.assert_array_equal(full.channels["orientation"][4:8], meri.channels["orientation"])
    np.testing.assert_array_equal(full.index, np.arange(frames))
