"""The skinning model itself, on the fast procedural capsule body."""

import numpy as np
import pytest
import torch

from hps_core.body import BodyModel, load_body_model, tpose_pose
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import VERTEX_SET_NAMES
from hps_core.config import BodySection, load_config
from hps_core.errors import InputError


def forward(model, pose, trans, ids=None):
    pose = torch.as_tensor(pose, dtype=torch.float64)
    trans = torch.as_tensor(trans, dtype=torch.float64)
    return model.forward(pose, trans, ids)


def test_zero_pose_is_the_rest_pose_moved_to_trans(capsule_body):
    m = capsule_body
    trans = np.array([[1.0, 2.0, 3.0]])
    out = forward(m, np.zeros((1, 24, 3)), trans, np.arange(m.num_vertices))
    shift = trans[0] - m.rest_joints[0]  # trans is the pelvis position
    np.testing.assert_allclose(out.joints[0].numpy(), m.rest_joints + shift, atol=1e-12)
    np.testing.assert_allclose(out.vertices[0].numpy(), m.rest_vertices + shift, atol=1e-12)
    np.testing.assert_allclose(out.rotations[0].numpy(), np.tile(np.eye(3), (24, 1, 1)), atol=1e-12)


def test_numpy_posing_matches_the_torch_forward(capsule_body):
    m = capsule_body
    rng = np.random.default_rng(5)
    pose = rng.normal(0, 0.6, (7, 24, 3))
    pose[0] = 0.0
    pose[1, 3] = [1e-9, 0, 0]  # a tiny angle keeps its digits
    trans = rng.normal(0, 10, (7, 3))
    ids = np.arange(0, m.num_vertices, 7)
    joints, rotations, verts = m.posed(pose, trans, ids, chunk=3)
    out = forward(m, pose, trans, ids)
    np.testing.assert_allclose(joints, out.joints.numpy(), atol=1e-12)
    np.testing.assert_allclose(rotations, out.rotations.numpy(), atol=1e-12)
    assert verts.dtype == np.float32 and verts.shape == (7, len(ids), 3)
    np.testing.assert_allclose(verts, out.vertices.numpy(), atol=1e-5)  # float32 at 10 m
    assert m.posed(pose[:0], trans[:0], ids)[2].shape == (0, len(ids), 3)
    with pytest.raises(ValueError, match=r"pose must be \(T, 24, 3\)"):
        m.posed(pose[:, :23], trans)


def test_elbow_rotation_known_answer(capsule_body):
    m = capsule_body
    pose = np.zeros((1, 24, 3))
    pose[0, J["left_elbow"]] = [0.0, 0.0, np.pi / 2]  # forearm swings from +X to +Y
    out = forward(m, pose, m.rest_joints[None, 0])
    joints = out.joints[0].numpy()
    forearm = m.rest_joints[J["left_wrist"], 0] - m.rest_joints[J["left_elbow"], 0]
    np.testing.assert_allclose(joints[J["left_wrist"]], m.rest_joints[J["left_elbow"]] + [0, forearm, 0], atol=1e-12)
    np.testing.assert_allclose(joints[J["right_wrist"]], m.rest_joints[J["right_wrist"]], atol=1e-12)


def test_root_rotation_rotates_the_body_about_the_pelvis(capsule_body):
    m = capsule_body
    pose = np.zeros((1, 24, 3))
    pose[0, 0] = [0.0, 0.0, np.pi]
    trans = np.array([[0.5, 0.5, 1.0]])
    out = forward(m, pose, trans, np.arange(m.num_vertices))
    expected = (m.rest_vertices - m.rest_joints[0]) * [-1, -1, 1] + trans[0]
    np.testing.assert_allclose(out.vertices[0].numpy(), expected, atol=1e-12)


def test_subset_equals_full(capsule_body):
    m = capsule_body
    rng = np.random.default_rng(1)
    pose, trans = rng.normal(0, 0.5, (5, 24, 3)), rng.normal(0, 1, (5, 3))
    full = forward(m, pose, trans, np.arange(m.num_vertices))
    ids = rng.choice(m.num_vertices, 300, replace=False)
    sub = forward(m, pose, trans, ids)
    np.testing.assert_allclose(sub.vertices.numpy(), full.vertices.numpy()[:, ids], atol=1e-12)
    np.testing.assert_allclose(sub.joints.numpy(), full.joints.numpy(), atol=1e-12)
    none = forward(m, pose, trans)
    assert none.vertices.shape == (5, 0, 3)


def test_gradcheck(capsule_body):
    m = capsule_body
    rng = np.random.default_rng(2)
    pose = torch.tensor(rng.normal(0, 0.4, (2, 24, 3)), requires_grad=True)
    trans = torch.tensor(rng.normal(0, 1, (2, 3)), requires_grad=True)
    ids = m.vertex_set_ids()[:40]

    def f(p, t):
        out = m.forward(p, t, ids)
        return out.vertices, out.joints

    assert torch.autograd.gradcheck(f, (pose, trans), eps=1e-6, atol=1e-5)


def test_gradient_is_finite_at_the_zero_pose(capsule_body):
    pose = torch.zeros(1, 24, 3, dtype=torch.float64, requires_grad=True)
    out = capsule_body.forward(pose, torch.zeros(1, 3, dtype=torch.float64), np.arange(10))
    out.vertices.sum().backward()
    assert torch.isfinite(pose.grad).all()


def test_bad_shapes_raise(capsule_body):
    with pytest.raises(ValueError, match=r"\(T, 24, 3\)"):
        capsule_body.forward(torch.zeros(2, 23, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"trans"):
        capsule_body.forward(torch.zeros(2, 24, 3), torch.zeros(3, 3))


def test_npz_round_trip(capsule_body, tmp_path):
    path = tmp_path / "m.npz"
    capsule_body.save_npz(path)
    back = BodyModel.load_npz(path)
    for key in ("rest_vertices", "faces", "rest_joints", "skin_joints", "skin_weights"):
        np.testing.assert_array_equal(getattr(back, key), getattr(capsule_body, key))
    assert set(back.vertex_sets) == set(VERTEX_SET_NAMES)


def test_skin_weights_are_sparse_and_normalized(capsule_body):
    assert capsule_body.skin_weights.shape[1] <= 8
    np.testing.assert_allclose(capsule_body.skin_weights.sum(axis=1), 1.0)


def test_tpose_straightens_the_limbs(capsule_body):
    import dataclasses

    m = capsule_body
    # A skeleton whose rest pose has the arms down and bent and the legs apart.
    bend = np.zeros((1, 24, 3))
    bend[0, J["left_shoulder"]], bend[0, J["right_shoulder"]] = [0, -0.3, -0.8], [0, 0.3, 0.8]
    bend[0, J["left_elbow"]], bend[0, J["right_elbow"]] = [0, 0, 0.7], [0, 0, -0.7]
    bend[0, J["left_hip"]], bend[0, J["right_hip"]] = [0.2, 0.3, 0], [0.1, -0.25, 0]
    bend[0, J["left_knee"]] = [0.5, 0, 0]
    bent = forward(m, bend, m.rest_joints[None, 0]).joints[0].numpy()
    bent_model = dataclasses.replace(m, rest_joints=bent)
    out = forward(bent_model, tpose_pose(bent)[None], bent[None, 0])
    j = out.joints[0].numpy()
    for side, sign in (("left", 1), ("right", -1)):
        for a, b, direction in (
            ("shoulder", "elbow", [sign, 0, 0]),
            ("elbow", "wrist", [sign, 0, 0]),
            ("hip", "knee", [0, 0, -1]),
            ("knee", "ankle", [0, 0, -1]),
        ):
            d = j[J[f"{side}_{b}"]] - j[J[f"{side}_{a}"]]
            np.testing.assert_allclose(d / np.linalg.norm(d), direction, atol=1e-9)
    # The spine and head are left as they were.
    np.testing.assert_allclose(j[J["head"]], bent[J["head"]], atol=1e-12)


def test_load_body_model_dispatch_and_errors(tmp_path):
    assert load_body_model(load_config(None, ["body.model=capsule"]).body).name == "capsule"
    with pytest.raises(InputError, match="expected one of anny, smpl, capsule, got 'smplx'"):
        load_config(None, ["body.model=smplx"])  # the loader refuses it before any model is made
    with pytest.raises(InputError, match="unknown body model"):
        load_body_model(BodySection(model="smplx"))  # a section built in code is still checked
    with pytest.raises(InputError, match="does not ship SMPL"):
        load_body_model(load_config(None, ["body.model=smpl"]).body)
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        load_body_model(load_config(None, ["body.height=1.5"]).body)


def test_vertex_set_json_round_trip_and_errors(capsule_body, tmp_path):
    import json

    from hps_core.body.vertex_sets import load_vertex_sets, save_vertex_sets

    path = tmp_path / "sets.json"
    save_vertex_sets(path, capsule_body.vertex_sets, "capsule", capsule_body.num_vertices)
    back = load_vertex_sets(path, "capsule", capsule_body.num_vertices)
    for name in VERTEX_SET_NAMES:
        np.testing.assert_array_equal(back[name], capsule_body.vertex_sets[name])
    # A user's file replaces the defaults through the config.
    config = load_config(None, ["body.model=capsule", f"body.vertex_sets={json.dumps(str(path))}"])
    assert load_body_model(config.body).vertex_sets.keys() == back.keys()

    good = json.loads(path.read_text())
    cases = [
        ("{not json", "not valid JSON"),
        (json.dumps(dict(good, body_model="anny")), "for body model 'anny'"),
        (json.dumps(dict(good, vertex_count=5)), "mesh of 5 vertices"),
        (json.dumps(dict(good, sets=dict(good["sets"], hips=[]))), "'hips' must be a non-empty list"),
        (json.dumps(dict(good, sets=dict(good["sets"], hips=[10**7]))), "outside 0.."),
        (json.dumps(dict(good, sets=dict(good["sets"], elbow=[1]))), "unknown vertex sets"),
    ]
    for text, problem in cases:
        path.write_text(text)
        with pytest.raises(InputError, match=problem):
            load_vertex_sets(path, "capsule", capsule_body.num_vertices)
    with pytest.raises(InputError, match="does not exist"):
        load_vertex_sets(tmp_path / "none.json", "capsule", capsule_body.num_vertices)
