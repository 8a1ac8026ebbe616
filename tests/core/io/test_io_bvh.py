import re

import numpy as np
import pytest
from helpers import real_file
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hps_core.errors import InputError
from hps_core.io.bvh import BvhMotion, axis_rotations, format_bvh_summary, read_bvh, summarize_bvh, write_bvh

WALK = "cmu_bvh/walk.bvh"
JUMP = "cmu_bvh/jump.bvh"

# A shoulder, an elbow and a fixed wrist along +Y. The root rotates Z, X, Y; the
# elbow Z, X, Y; the wrist has no channels. Expected positions are worked out by
# hand in test_tiny_arm_by_hand.
TINY = """\
HIERARCHY
ROOT Shoulder
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Elbow
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Wrist
    {
      OFFSET 0 2 0
      End Site
      {
        OFFSET 0 0.5 0
      }
    }
  }
}
MOTION
Frames: 4
Frame Time: 0.04
0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 0 0 0
0 0 0 90 90 0 0 0 0
0 0 0 0 0 0 90 0 0
"""

XSENS_JOINTS = [  # (name, parent name, offset in cm, end site)
    ("Hips", None, (0, 0, 0), None),
    ("Chest", "Hips", (0, 10, 0), None),
    ("Chest2", "Chest", (0, 10, 0), None),
    ("Chest3", "Chest2", (0, 10, 0), None),
    ("Chest4", "Chest3", (0, 10, 0), None),
    ("Neck", "Chest4", (0, 15, 0), None),
    ("Head", "Neck", (0, 10, 0), (0, 18, 0)),
    ("RightCollar", "Chest4", (-3, 12, 0), None),
    ("RightShoulder", "RightCollar", (-15, 0, 0), None),
    ("RightElbow", "RightShoulder", (-28, 0, 0), None),
    ("RightWrist", "RightElbow", (-25, 0, 0), (-18, 0, 0)),
    ("LeftCollar", "Chest4", (3, 12, 0), None),
    ("LeftShoulder", "LeftCollar", (15, 0, 0), None),
    ("LeftElbow", "LeftShoulder", (28, 0, 0), None),
    ("LeftWrist", "LeftElbow", (25, 0, 0), (18, 0, 0)),
    ("RightHip", "Hips", (-9, 0, 0), None),
    ("RightKnee", "RightHip", (0, -42, 0), None),
    ("RightAnkle", "RightKnee", (0, -41, 0), None),
    ("RightToe", "RightAnkle", (0, -7, 14), (0, 0, 5)),
    ("LeftHip", "Hips", (9, 0, 0), None),
    ("LeftKnee", "LeftHip", (0, -42, 0), None),
    ("LeftAnkle", "LeftKnee", (0, -41, 0), None),
    ("LeftToe", "LeftAnkle", (0, -7, 14), (0, 0, 5)),
]


def tiny_file(tmp_path, text=TINY, name="tiny.bvh"):
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(path) -> InputError:
    with pytest.raises(InputError) as info:
        read_bvh(path)
    return info.value


# --- the real CMU file ------------------------------------------------------


def test_walk_known_answers():
    path = real_file(WALK)
    m = read_bvh(path)
    text = path.read_text()
    assert m.num_joints == 31 and len(m.parents) == 31
    assert m.num_frames == 344 and m.frames.shape == (344, 31 * 3 + 3)
    assert abs(m.frame_time - 1 / 120) < 1e-6 and abs(m.frame_rate - 120) < 0.01
    assert m.joint_names[0] == "Hips" and m.joint_names[2] == "LeftUpLeg"
    assert m.parents[0] == -1 and m.parents[m.joint_names.index("LeftUpLeg")] == m.joint_names.index("LHipJoint")
    assert len(m.end_sites) == text.count("End Site") == 7
    assert {m.rotation_order(j) for j in range(31)} == {"ZYX"}
    assert m.channels[0] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
    np.testing.assert_array_equal(m.offsets[2], [1.65674, -1.80282, 0.62477])
    np.testing.assert_array_equal(m.frames[0, :3], [10.4194, 16.7048, -30.1003])
    assert m.local_rotations.shape == (344, 31, 3, 3) and m.local_translations.shape == (344, 31, 3)


def test_walk_rotations_are_intrinsic_euler_in_channel_order():
    m = read_bvh(real_file(WALK))
    start = 0
    for j, chans in enumerate(m.channels):
        angles = m.frames[:, start + len(chans) - 3 : start + len(chans)]  # ZYX are the last three
        expected = Rotation.from_euler("ZYX", angles, degrees=True).as_matrix()
        np.testing.assert_allclose(m.local_rotations[:, j], expected, atol=1e-12)
        start += len(chans)
    np.testing.assert_allclose(m.local_translations[:, 0], m.offsets[0] + m.frames[:, :3])


def test_walk_global_transforms_keep_bone_lengths():
    m = read_bvh(real_file(WALK))
    rot, pos = m.global_transforms()
    assert rot.shape == (344, 31, 3, 3) and pos.shape == (344, 31, 3)
    child = np.flatnonzero(m.parents >= 0)
    lengths = np.linalg.norm(pos[:, child] - pos[:, m.parents[child]], axis=-1)
    np.testing.assert_allclose(
        lengths, np.broadcast_to(np.linalg.norm(m.offsets[child], axis=-1), lengths.shape), atol=1e-9
    )
    np.testing.assert_allclose(
        np.einsum("tjab,tjcb->tjac", rot, rot), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    np.testing.assert_array_equal(pos[:, 0], m.frames[:, :3])  # the root offset is zero


@pytest.mark.parametrize("name", [WALK, JUMP])
def test_real_files_round_trip(tmp_path, name):
    m = read_bvh(real_file(name))
    out = tmp_path / "copy.bvh"
    write_bvh(out, m)
    back = read_bvh(out)
    assert back.joint_names == m.joint_names and back.channels == m.channels
    np.testing.assert_array_equal(back.parents, m.parents)
    np.testing.assert_allclose(back.frames, m.frames, rtol=0, atol=1e-6)
    np.testing.assert_allclose(back.offsets, m.offsets, rtol=0, atol=1e-6)
    assert back.end_sites.keys() == m.end_sites.keys()
    for j in m.end_sites:
        np.testing.assert_allclose(back.end_sites[j], m.end_sites[j], rtol=0, atol=1e-6)
    assert abs(back.frame_time - m.frame_time) < 1e-12
    np.testing.assert_allclose(back.global_transforms()[1], m.global_transforms()[1], rtol=0, atol=1e-6)
    assert list(tmp_path.iterdir()) == [out]  # no temporary left behind


def test_summary_of_walk():
    path = real_file(WALK)
    s = summarize_bvh(path)
    assert s["file"] == str(path) and s["format"] == "BVH"
    assert s["joints"] == 31 and s["joint_names"][0] == "Hips" and s["end_sites"] == 7
    assert s["channels"] == 96 and s["rotation_orders"] == ["ZYX"]
    assert s["frames"] == 344 and abs(s["frame_rate"] - 120) < 0.01
    assert abs(s["duration_s"] - 344 / 120) < 1e-3 and s["root_translation"] is True
    text = format_bvh_summary(s)
    assert text.splitlines()[0] == str(path)
    assert "31 joints, 7 end sites" in text and "ZYX" in text and "120.000 Hz" in text and "344" in text


# --- hand-made files ----------------------------------------------------------


def test_tiny_arm_by_hand(tmp_path):
    m = read_bvh(tiny_file(tmp_path))
    assert m.joint_names == ["Shoulder", "Elbow", "Wrist"]
    np.testing.assert_array_equal(m.parents, [-1, 0, 1])
    assert m.channels[2] == [] and list(m.end_sites) == [2]
    np.testing.assert_array_equal(m.end_sites[2], [0, 0.5, 0])
    np.testing.assert_array_equal(m.rest_positions(), [[0, 0, 0], [0, 1, 0], [0, 3, 0]])
    rot, pos = m.global_transforms()
    expected = np.array(
        [
            [[0, 0, 0], [0, 1, 0], [0, 3, 0]],  # rest
            [[1, 2, 3], [0, 2, 3], [-2, 2, 3]],  # root moved and turned 90 about Z: +Y goes to -X
            [[0, 0, 0], [0, 0, 1], [0, 0, 3]],  # Z then X (intrinsic): +Y -> +Z
            [[0, 0, 0], [0, 1, 0], [-2, 1, 0]],  # only the elbow turns 90 about Z
        ],
        dtype=float,
    )
    np.testing.assert_allclose(pos, expected, atol=1e-12)
    # Rz(90) @ Rx(90): the columns are the images of X, Y, Z.
    np.testing.assert_allclose(rot[2, 0], [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(rot[3, 2], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_array_equal(m.local_translations[1, 0], [1, 2, 3])
    assert m.frame_time == 0.04 and m.frame_rate == 25.0


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "ZX", "Y", ""])
def test_any_channel_order_is_intrinsic(order):
    rng = np.random.default_rng(len(order))
    angles = rng.uniform(-180, 180, (20, len(order)))
    m = BvhMotion.from_frames(
        ["A"],
        [-1],
        [[0, 0, 0]],
        [[f"{a}rotation" for a in order] + ["Xposition"]],
        np.concatenate([angles, np.ones((20, 1))], axis=1),
        0.01,
    )
    expected = Rotation.from_euler(order, angles, degrees=True).as_matrix() if order else np.eye(3)
    np.testing.assert_allclose(m.local_rotations[:, 0], np.broadcast_to(expected, (20, 3, 3)), atol=1e-12)
    np.testing.assert_array_equal(m.local_translations[:, 0], np.broadcast_to([1, 0, 0], (20, 3)))


def test_axis_rotations_are_right_handed():
    # A quarter turn about each axis takes the next axis to the one after it.
    for axis in range(3):
        r = axis_rotations(axis, np.array(90.0))
        np.testing.assert_allclose(r @ np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3], atol=1e-15)


def test_position_channels_on_a_child_and_interleaved(tmp_path):
    text = TINY.replace(
        "CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 4 Xrotation Yposition Zrotation Xposition"
    )
    text = text.replace("0 0 0 0 0 0 0 0 0\n", "0 0 0 0 0 0 90 0.5 90 2\n", 1)
    text = re.sub(
        r"(?m)^(\d [^\n]*)$", lambda mt: mt.group(1) if len(mt.group(1).split()) == 10 else mt.group(1) + " 0", text
    )
    m = read_bvh(tiny_file(tmp_path, text))
    assert m.channels[1] == ["Xrotation", "Yposition", "Zrotation", "Xposition"]
    np.testing.assert_array_equal(m.local_translations[0, 1], [2, 1.5, 0])
    np.testing.assert_allclose(m.local_rotations[0, 1], axis_rotations(0, 90) @ axis_rotations(2, 90), atol=1e-15)
    write_bvh(tmp_path / "again.bvh", m)
    np.testing.assert_array_equal(read_bvh(tmp_path / "again.bvh").frames, m.frames)


def test_several_roots(tmp_path):
    second = "ROOT Prop\n{\n  OFFSET 5 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n}\nMOTION"
    text = TINY.replace("MOTION", second, 1)
    text = re.sub(r"(?m)^(\d [^\n]*)$", r"\1 1 1 1", text)
    m = read_bvh(tiny_file(tmp_path, text))
    np.testing.assert_array_equal(m.parents, [-1, 0, 1, -1])
    np.testing.assert_array_equal(m.global_transforms()[1][:, 3], np.broadcast_to([6, 1, 1], (4, 3)))
    write_bvh(tmp_path / "again.bvh", m)
    back = read_bvh(tmp_path / "again.bvh")
    np.testing.assert_array_equal(back.parents, m.parents)
    np.testing.assert_array_equal(back.frames, m.frames)


def test_xsens_style_yxz_file_written_and_read_back(tmp_path):
    names = [j[0] for j in XSENS_JOINTS]
    parents = [-1 if p is None else names.index(p) for _, p, _, _ in XSENS_JOINTS]
    channels = [
        ["Xposition", "Yposition", "Zposition"] * (j == 0) + ["Yrotation", "Xrotation", "Zrotation"]
        for j in range(len(names))
    ]
    rng = np.random.default_rng(7)
    T = 60
    frames = np.concatenate([rng.normal(0, 50, (T, 3)), rng.uniform(-180, 180, (T, 3 * len(names)))], axis=1)
    end_sites = {j: np.array(e, float) for j, (_, _, _, e) in enumerate(XSENS_JOINTS) if e is not None}
    motion = BvhMotion.from_frames(names, parents, [j[2] for j in XSENS_JOINTS], channels, frames, 1 / 60, end_sites)
    path = tmp_path / "xsens.bvh"
    write_bvh(path, motion)
    assert path.read_text().count("CHANNELS 3 Yrotation Xrotation Zrotation") == len(names) - 1

    back = read_bvh(path)
    assert back.joint_names == names and back.channels == channels
    np.testing.assert_array_equal(back.parents, parents)
    np.testing.assert_array_equal(back.frames, frames)
    assert back.frame_time == 1 / 60 and sorted(back.end_sites) == sorted(end_sites)
    assert summarize_bvh(path)["rotation_orders"] == ["YXZ"]
    for j in range(len(names)):
        angles = frames[:, 3 + 3 * j : 6 + 3 * j]
        np.testing.assert_allclose(
            back.local_rotations[:, j], Rotation.from_euler("YXZ", angles, degrees=True).as_matrix(), atol=1e-12
        )
    rot, pos = back.global_transforms()
    head, hips, chest4 = names.index("Head"), 0, names.index("Chest4")
    # Hips -> Head is a chain, so the head's global rotation is the product down the chain.
    chain = back.local_rotations[:, hips]
    for j in range(1, head + 1):
        chain = chain @ back.local_rotations[:, j]
    np.testing.assert_allclose(rot[:, head], chain, atol=1e-12)
    np.testing.assert_allclose(pos[:, 0], frames[:, :3], atol=1e-12)
    lengths = np.linalg.norm(pos[:, names.index("LeftCollar")] - pos[:, chest4], axis=-1)
    np.testing.assert_allclose(lengths, np.hypot(3, 12))


def test_from_frames_rejects_inconsistent_pieces():
    with pytest.raises(ValueError, match="depth-first"):
        BvhMotion.from_frames(
            ["a", "b", "c", "d"], [-1, 0, 0, 1], np.zeros((4, 3)), [["Xrotation"]] * 4, np.zeros((1, 4)), 0.1
        )
    with pytest.raises(ValueError, match="frames must be"):
        BvhMotion.from_frames(["a"], [-1], np.zeros((1, 3)), [["Xrotation"]], np.zeros((1, 2)), 0.1)
    with pytest.raises(ValueError, match="unique"):
        BvhMotion.from_frames(["a", "a"], [-1, 0], np.zeros((2, 3)), [["Xrotation"], []], np.zeros((1, 1)), 0.1)


# --- errors -------------------------------------------------------------------


def replace_line(text: str, lineno: int, new: str) -> str:
    lines = text.split("\n")
    lines[lineno - 1] = new
    return "\n".join(lines)


TINY_ERRORS = [  # (edit of TINY, expected line, expected words in the problem)
    (
        lambda t: t.replace("Yrotation\n  JOINT", "Wrotation\n  JOINT"),
        5,
        "unknown channel 'Wrotation' in ROOT Shoulder",
    ),
    (
        lambda t: t.replace("Zrotation Xrotation Yrotation\n    JOINT", "Zrotation Wrotation Yrotation\n    JOINT"),
        9,
        "unknown channel 'Wrotation' in JOINT Elbow",
    ),
    (lambda t: t.replace("CHANNELS 3", "CHANNELS 4"), 9, "declares 4 channels but lists 3"),
    (lambda t: t.replace("CHANNELS 3", "CHANNELS x"), 9, "count 'x', not a whole number"),
    (
        lambda t: t.replace("Xrotation Yrotation\n    JOINT", "Xrotation Xrotation\n    JOINT"),
        9,
        "channel Xrotation appears twice in JOINT Elbow",
    ),
    (lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 1"), 8, "OFFSET of JOINT Elbow needs 3 numbers, found 2"),
    (lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 one 0"), 8, "OFFSET of JOINT Elbow has 'one', not a number"),
    (lambda t: t.replace("OFFSET 0 2 0", "OFFSET 0 nan 0"), 12, "OFFSET of JOINT Wrist is not finite"),
    (lambda t: t.replace("      OFFSET 0 2 0\n", ""), 16, "JOINT Wrist has no OFFSET"),
    (lambda t: t.replace("JOINT Wrist", "JOINT Elbow"), 10, "duplicate joint name 'Elbow'"),
    (lambda t: t.replace("JOINT Wrist", "JOINT"), 10, "JOINT without a name"),
    (lambda t: t.replace("End Site", "End Sight"), 13, "expected 'End Site' in JOINT Wrist, found 'End Sight'"),
    (lambda t: t.replace("HIERARCHY", "HIERARCHIE"), 1, "expected HIERARCHY at the start"),
    (lambda t: t.replace("MOTION", "MOVEMENT"), 20, "expected ROOT or MOTION, found 'MOVEMENT'"),
    (lambda t: t.split("MOTION")[0], 19, "unexpected end of file: no MOTION section"),
    (lambda t: t[: t.index("JOINT Wrist")] + "JOINT Wrist\n    {\n", 11, "unexpected end of file inside JOINT Wrist"),
    (lambda t: t[: t.index("End Site") + 20], 14, "unexpected end of file inside End Site of JOINT Wrist"),
    (
        lambda t: t.replace("OFFSET 0 1 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n", "OFFSET 0 1 0\n").replace(
            "      }\n    }\n", "      }\n    }\n    CHANNELS 1 Xrotation\n", 1
        ),
        17,
        "CHANNELS of JOINT Elbow must come before its children",
    ),
    (lambda t: t.replace("Frame Time: 0.04", "Frame Time: -0.04"), 22, "Frame Time must be positive"),
    (lambda t: t.replace("Frame Time: 0.04", "Frame Time: 0"), 22, "Frame Time must be positive"),
    (lambda t: t.replace("Frame Time: 0.04", "Frame Time: soon"), 22, "Frame Time 'soon' is not a number"),
    (lambda t: t.replace("Frame Time: 0.04", "FrameTime 0.04"), 22, "expected 'Frame Time: <value>'"),
    (lambda t: t.replace("Frames: 4", "Frames: four"), 21, "Frames: 'four' is not a whole number"),
    (lambda t: t.replace("Frames: 4", "Frames: -4"), 21, "Frames must not be negative"),
    (lambda t: t.replace("Frames: 4", "Frames: 5"), 26, "file ends after 4 of 5 frames"),
    (lambda t: t.replace("Frames: 4", "Frames: 3"), 26, "more frame lines than the 3 of Frames:"),
    (lambda t: replace_line(t, 24, "1 2 3 90 0 0 0 0"), 24, "frame 1 has 8 values, expected 9 (3 joints)"),
    (lambda t: replace_line(t, 25, "0 0 0 90 90 0 0 0 0 0"), 25, "frame 2 has 10 values, expected 9 (3 joints)"),
    (lambda t: replace_line(t, 25, "0 0 0 90 ninety 0 0 0 0"), 25, "frame 2: 'ninety' is not a number"),
    (lambda t: replace_line(t, 26, "0 0 0 0 0 0 inf 0 0"), 26, "frame 3 value 6 is 'inf', not finite"),
    (lambda t: replace_line(t, 26, "0 0 0 0 0 0 9\x000 0 0"), 26, "contains a NUL byte"),
]


@pytest.mark.parametrize("edit,line,words", TINY_ERRORS, ids=[e[2][:40] for e in TINY_ERRORS])
def test_malformed_files_name_line_and_element(tmp_path, edit, line, words):
    path = tiny_file(tmp_path, edit(TINY))
    err = error_of(path)
    assert err.source == f"{path}:{line}", err
    assert words in err.problem, err


def test_real_file_with_a_short_frame(tmp_path):
    lines = real_file(WALK).read_bytes().split(b"\n")
    first = next(i for i, line in enumerate(lines) if line.startswith(b"Frame Time")) + 1
    lines[first + 12] = b" ".join(lines[first + 12].split()[:-1])
    path = tmp_path / "walk.bvh"
    path.write_bytes(b"\n".join(lines))
    err = error_of(path)
    assert err.source == f"{path}:{first + 13}"
    assert err.problem == "frame 12 has 95 values, expected 96 (31 joints)"


def test_missing_empty_and_odd_files(tmp_path):
    assert error_of(tmp_path / "nope.bvh").problem == "file does not exist"
    assert error_of(tmp_path).problem == "is not a file"
    assert error_of(tiny_file(tmp_path, "")).problem == "file is empty"
    assert error_of(tiny_file(tmp_path, " \n\t\r\n")).problem == "file is empty"
    assert "no joint has CHANNELS" in error_of(tiny_file(tmp_path, re.sub(r"(?m)^ *CHANNELS.*\n", "", TINY))).problem
    latin = tmp_path / "latin.bvh"  # older exporters write names in Latin-1
    latin.write_bytes(TINY.replace("Wrist", "Poign\xe9e").encode("latin-1"))
    assert read_bvh(latin).joint_names[2] == "Poign\xe9e"
    bom = tmp_path / "bom.bvh"
    bom.write_bytes(b"\xef\xbb\xbf" + TINY.replace("\n", "\r\n").encode())
    assert read_bvh(bom).num_frames == 4


# --- fuzz ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_walk() -> bytes:
    """walk.bvh cut to its first 6 frames: the same hierarchy, fast to parse."""
    text = real_file(WALK).read_bytes()
    head, motion = text.split(b"MOTION", 1)
    lines = motion.split(b"\n")
    at = next(i for i, line in enumerate(lines) if line.startswith(b"Frame Time"))
    return head + b"MOTION\nFrames: 6\n" + b"\n".join(lines[at : at + 7]) + b"\n"


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("bvh_fuzz")


def mutations(data: bytes):
    n = len(data)
    pos = st.integers(0, n - 1)
    return st.one_of(
        st.tuples(st.just("truncate"), pos, st.just(b"")),
        st.tuples(st.just("delete"), pos, st.integers(1, 40)),
        st.tuples(st.just("insert"), pos, st.binary(min_size=1, max_size=8)),
        st.tuples(st.just("replace"), pos, st.binary(min_size=1, max_size=8)),
        st.tuples(
            st.just("garbage"),
            st.integers(0, 10_000),
            st.sampled_from([b"x", b"nan", b"-", b"1e999", b"", b"1.2.3", b"{", b"}", b"0x1f", b"\xff"]),
        ),
        st.tuples(st.just("dropline"), st.integers(0, 10_000), st.just(b"")),
    )


def apply(data: bytes, op) -> bytes:
    kind, where, what = op
    if kind == "truncate":
        return data[:where]
    if kind == "delete":
        return data[:where] + data[where + what :]
    if kind == "insert":
        return data[:where] + what + data[where:]
    if kind == "replace":
        return data[:where] + what + data[where + len(what) :]
    if kind == "garbage":
        numbers = list(re.finditer(rb"-?\d+(\.\d+)?", data))
        if not numbers:
            return data
        m = numbers[where % len(numbers)]
        return data[: m.start()] + what + data[m.end() :]
    lines = data.split(b"\n")
    del lines[where % len(lines)]
    return b"\n".join(lines)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzzed_walk_reads_or_raises_input_error(short_walk, fuzz_dir, data):
    mutated = short_walk
    for _ in range(data.draw(st.integers(1, 3))):
        mutated = apply(mutated, data.draw(mutations(mutated))) if mutated else mutated
    path = fuzz_dir / "fuzzed.bvh"
    path.write_bytes(mutated)
    try:
        motion = read_bvh(path)
    except InputError as err:
        assert err.source.startswith(str(path))
        return
    assert isinstance(motion, BvhMotion)
    assert motion.local_rotations.shape == (motion.num_frames, motion.num_joints, 3, 3)
    assert np.isfinite(motion.global_transforms()[1]).all()
