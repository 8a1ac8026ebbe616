import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hps_core.body.skeleton import JOINT_INDEX, JOINT_NAMES
from hps_core.errors import InputError
from hps_core.io.hps_txt import ORDER, TRIPLET_JOINTS, read_hps_pose, read_hps_trans, write_hps_pose, write_hps_trans

# The documented file layout, spelled out independently of ORDER.
FILE_TRIPLETS = (
    "pelvis",
    None,
    "left_hip",
    "left_knee",
    "left_ankle",
    "left_foot",
    "right_hip",
    "right_knee",
    "right_ankle",
    "right_foot",
    "spine1",
    "spine2",
    "spine3",
    "left_collar",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "left_hand",
    "neck",
    "head",
    "right_collar",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "right_hand",
)


def matrices(pose):
    return Rotation.from_rotvec(np.asarray(pose).reshape(-1, 3)).as_matrix()


def write_rows(path, rows):
    path.write_text("\n".join(" ".join(f"{v:g}" for v in row) for row in np.atleast_2d(rows)) + "\n")
    return path


def unity_rows(triplets: dict[int, tuple[float, float, float]], frames=1):
    """Rows (frames, 75) with the given file triplets set, all else zero."""
    rows = np.zeros((frames, 25, 3))
    for k, angles in triplets.items():
        rows[:, k] = angles
    return rows.reshape(frames, 75)


def error_of(reader, path) -> InputError:
    with pytest.raises(InputError) as info:
        reader(path)
    return info.value


def test_layout_constants():
    assert TRIPLET_JOINTS == FILE_TRIPLETS
    assert sorted(ORDER) == list(range(24))
    dropped = [name for name in FILE_TRIPLETS if name is not None]
    assert [dropped[ORDER[j]] for j in range(24)] == list(JOINT_NAMES)


def test_round_trip_random_poses(tmp_path):
    rng = np.random.default_rng(3)
    pose = Rotation.random(40 * 24, random_state=rng).as_rotvec().reshape(40, 24, 3)
    write_hps_pose(tmp_path / "p_pose.txt", pose)
    back = read_hps_pose(tmp_path / "p_pose.txt")
    assert back.shape == (40, 24, 3)
    np.testing.assert_allclose(matrices(back), matrices(pose), atol=1e-6)
    assert list(tmp_path.iterdir()) == [tmp_path / "p_pose.txt"]  # atomic: no temporary left


def test_round_trip_of_a_file_and_at_gimbal_lock(tmp_path):
    rng = np.random.default_rng(4)
    rows = rng.uniform(-180, 180, (10, 75))
    rows[:, 3:6] = 0  # the unused triplet, as the writer writes it
    rows[0, 0::3] = 90  # Unity x = 90: Y and Z share an axis
    rows[1, 0::3] = -90
    pose = read_hps_pose(write_rows(tmp_path / "a_pose.txt", rows))
    write_hps_pose(tmp_path / "b_pose.txt", pose)
    again = read_hps_pose(tmp_path / "b_pose.txt")
    np.testing.assert_allclose(matrices(again), matrices(pose), atol=1e-6)
    written = np.loadtxt(tmp_path / "b_pose.txt")
    assert written.shape == (10, 75) and not written[:, 3:6].any()


def test_unity_y_turn_on_the_left_knee(tmp_path):
    # A Unity +Y turn takes forward (+Z) to the right (+X), clockwise seen from
    # above. Here up is +Z, so it is -90 degrees about Z.
    knee = FILE_TRIPLETS.index("left_knee")
    assert knee == 3
    pose = read_hps_pose(write_rows(tmp_path / "k_pose.txt", unity_rows({knee: (0, 90, 0)})))
    expected = np.zeros((1, 24, 3))
    expected[0, JOINT_INDEX["left_knee"]] = [0, 0, -np.pi / 2]
    np.testing.assert_allclose(pose, expected, atol=1e-12)


@pytest.mark.parametrize(
    "angles,expected",
    [
        ((90, 0, 0), [np.pi / 2, 0, 0]),  # X is kept by the mirror and by Y up -> Z up
        ((0, 0, 90), [0, np.pi / 2, 0]),  # mirrored to -90 about Z (Y up), which becomes +90 about +Y (Z up)
    ],
)
def test_single_axis_answers(tmp_path, angles, expected):
    pose = read_hps_pose(write_rows(tmp_path / "s_pose.txt", unity_rows({0: angles})))
    np.testing.assert_allclose(pose[0, 0], expected, atol=1e-12)
    assert not pose[0, 1:].any()


def test_unity_euler_order_z_then_x_then_y(tmp_path):
    # Unity (x=90, y=90): Rx first, then Ry, both about the fixed axes. By hand
    # in Unity's frame it takes +X to -Z and +Z to -Y; through (x,y,z) -> (-x,-z,y)
    # that is: ours +X -> -Y and +Y -> +Z.
    pose = read_hps_pose(write_rows(tmp_path / "o_pose.txt", unity_rows({0: (90, 90, 0)})))
    m = matrices(pose[0, 0])[0]
    np.testing.assert_allclose(m @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(m @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_each_triplet_lands_on_its_documented_joint(tmp_path):
    for k, name in enumerate(FILE_TRIPLETS):
        rows = unity_rows({k: (10 + k, 20, 30)})
        pose = read_hps_pose(write_rows(tmp_path / "m_pose.txt", rows))
        moved = np.flatnonzero(np.abs(pose[0]).sum(axis=1) > 1e-9)
        assert list(moved) == ([] if name is None else [JOINT_INDEX[name]]), (k, name)


def test_writer_puts_each_joint_in_its_documented_triplet(tmp_path):
    for j, name in enumerate(JOINT_NAMES):
        pose = np.zeros((1, 24, 3))
        pose[0, j] = [0.1, 0.2, 0.3]
        write_hps_pose(tmp_path / "w_pose.txt", pose)
        written = np.loadtxt(tmp_path / "w_pose.txt").reshape(25, 3)
        assert list(np.flatnonzero(np.abs(written).sum(axis=1) > 1e-9)) == [FILE_TRIPLETS.index(name)]


def test_trans_negates_x_then_turns_y_up_to_z_up(tmp_path):
    trans = read_hps_trans(write_rows(tmp_path / "t_trans.txt", [[1, 2, 3], [-0.5, 1.5, 0.25]]))
    np.testing.assert_array_equal(trans, [[-1, -3, 2], [0.5, -0.25, 1.5]])
    rng = np.random.default_rng(5)
    trans = rng.normal(size=(30, 3))
    write_hps_trans(tmp_path / "u_trans.txt", trans)
    np.testing.assert_array_equal(read_hps_trans(tmp_path / "u_trans.txt"), trans)


def test_errors_name_file_line_and_problem(tmp_path):
    rows = unity_rows({}, frames=3)
    path = write_rows(tmp_path / "e_pose.txt", rows)
    lines = path.read_text().split("\n")

    lines_short = list(lines)
    lines_short[1] = " ".join(lines_short[1].split()[:-1])
    path.write_text("\n".join(lines_short))
    err = error_of(read_hps_pose, path)
    assert err.source == f"{path}:2" and err.problem == "frame 1 has 74 values, expected 75 (25 Euler triplets)"

    lines_bad = list(lines)
    lines_bad[2] = lines_bad[2].replace("0", "zero", 1)
    path.write_text("\n".join(lines_bad))
    err = error_of(read_hps_pose, path)
    assert err.source == f"{path}:3" and err.problem == "frame 2: 'zero' is not a number"

    path.write_text("\n".join([lines[0], "", lines[1].replace("0", "nan", 1)]))
    err = error_of(read_hps_pose, path)
    assert err.source == f"{path}:3" and "not finite" in err.problem

    path.write_text("")
    assert error_of(read_hps_pose, path).problem == "file is empty"
    path.write_text("\n \n")
    assert error_of(read_hps_pose, path).problem == "file is empty"
    assert error_of(read_hps_pose, tmp_path / "absent_pose.txt").problem == "file does not exist"

    trans = write_rows(tmp_path / "e_trans.txt", [[1, 2, 3], [1, 2, 3]])
    trans.write_text(trans.read_text().replace("1 2 3\n", "1 2\n", 1))
    err = error_of(read_hps_trans, trans)
    assert err.source == f"{trans}:1" and err.problem == "frame 0 has 2 values, expected 3 (x y z)"


def test_writers_reject_bad_arrays(tmp_path):
    with pytest.raises(ValueError, match=r"\(T, 24, 3\)"):
        write_hps_pose(tmp_path / "x_pose.txt", np.zeros((2, 23, 3)))
    with pytest.raises(ValueError, match="finite"):
        write_hps_trans(tmp_path / "x_trans.txt", np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="no frames"):
        write_hps_trans(tmp_path / "x_trans.txt", np.zeros((0, 3)))
    assert not list(tmp_path.iterdir())


# --- fuzz ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("hps_fuzz")


@pytest.fixture(scope="module")
def pose_bytes(fuzz_dir) -> bytes:
    pose = Rotation.random(5 * 24, random_state=11).as_rotvec().reshape(5, 24, 3)
    write_hps_pose(fuzz_dir / "seed_pose.txt", pose)
    return (fuzz_dir / "seed_pose.txt").read_bytes()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzzed_pose_file_reads_or_raises_input_error(pose_bytes, fuzz_dir, data):
    mutated = pose_bytes
    for _ in range(data.draw(st.integers(1, 3))):
        if not mutated:
            break
        where = data.draw(st.integers(0, len(mutated) - 1))
        kind = data.draw(st.sampled_from(["truncate", "delete", "insert", "replace", "garbage", "dropline"]))
        if kind == "truncate":
            mutated = mutated[:where]
        elif kind == "delete":
            mutated = mutated[:where] + mutated[where + data.draw(st.integers(1, 20)) :]
        elif kind in ("insert", "replace"):
            blob = data.draw(st.binary(min_size=1, max_size=6))
            mutated = mutated[:where] + blob + mutated[where + (len(blob) if kind == "replace" else 0) :]
        elif kind == "garbage":
            numbers = list(re.finditer(rb"-?\d+(\.\d+)?(e-?\d+)?", mutated))
            if numbers:
                m = numbers[where % len(numbers)]
                junk = data.draw(st.sampled_from([b"x", b"nan", b"inf", b"1e999", b"", b"--1", b"\xff", b"1,5"]))
                mutated = mutated[: m.start()] + junk + mutated[m.end() :]
        else:
            lines = mutated.split(b"\n")
            del lines[where % len(lines)]
            mutated = b"\n".join(lines)
    path = fuzz_dir / "fuzzed_pose.txt"
    path.write_bytes(mutated)
    try:
        pose = read_hps_pose(path)
    except InputError as err:
        assert err.source.startswith(str(path))
        return
    assert pose.ndim == 3 and pose.shape[1:] == (24, 3) and np.isfinite(pose).all()
