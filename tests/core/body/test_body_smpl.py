"""SMPL from a user's file: a tiny SMPL-format model built here, in both file kinds."""

import os
import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse
import torch
from scipy.spatial.transform import Rotation

from hps_core.body.capsule import make_capsule_body
from hps_core.body.skeleton import PARENTS
from hps_core.body.smpl_model import Y_TO_Z, load_smpl
from hps_core.errors import InputError


@pytest.fixture(scope="module")
def smpl_arrays():
    """An SMPL-format model (Y up) made from the capsule body, with random shape and pose spaces."""
    body = make_capsule_body()
    rng = np.random.default_rng(0)
    z_to_y = Y_TO_Z.T
    v = np.concatenate([body.rest_vertices, body.rest_joints]) @ z_to_y.T
    n = len(v)
    weights = np.zeros((n, 24))
    weights[: body.num_vertices] = body.dense_weights()
    weights[body.num_vertices + np.arange(24), np.arange(24)] = 1.0
    regressor = np.zeros((24, n))
    regressor[np.arange(24), body.num_vertices + np.arange(24)] = 1.0
    kintree = np.stack([np.where(PARENTS < 0, 4294967295, PARENTS), np.arange(24)]).astype(np.int64)
    return {
        "v_template": v,
        "f": body.faces.astype(np.uint32),
        "weights": weights,
        "J_regressor": scipy.sparse.csc_matrix(regressor),
        "kintree_table": kintree,
        "shapedirs": rng.normal(0, 0.01, (n, 3, 10)),
        "posedirs": rng.normal(0, 0.01, (n, 3, 207)),
    }


def reference_smpl(d, betas, pose_y, trans_y):
    """The SMPL function as published, in its own Y-up frame (numpy, one frame)."""
    v = d["v_template"] + d["shapedirs"][:, :, : len(betas)] @ betas
    joints = np.asarray(d["J_regressor"] @ v)
    rot = Rotation.from_rotvec(pose_y).as_matrix()
    v = v + d["posedirs"] @ (rot[1:] - np.eye(3)).ravel()
    g = np.zeros((24, 4, 4))
    for j, p in enumerate(PARENTS):
        local = np.eye(4)
        local[:3, :3] = rot[j]
        local[:3, 3] = joints[j] - (joints[p] if p >= 0 else 0)
        g[j] = local if p < 0 else g[p] @ local
    a = g.copy()
    a[:, :3, 3] -= np.einsum("jab,jb->ja", g[:, :3, :3], joints)
    blend = np.einsum("nj,jab->nab", d["weights"], a)
    return np.einsum("nab,nb->na", blend[:, :3, :3], v) + blend[:, :3, 3] + trans_y


def write_chumpy_pickle(path, arrays):
    """A pickle like the official ones: the big arrays wrapped in chumpy objects."""
    chumpy, chumpy_ch = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

    class Ch:
        pass

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    chumpy_ch.Ch = Ch
    sys.modules.update({"chumpy": chumpy, "chumpy.ch": chumpy_ch})
    try:
        data = {}
        for key, value in arrays.items():
            if key in ("v_template", "shapedirs", "posedirs", "weights"):
                wrapped = Ch()
                wrapped.__dict__.update({"x": value, "_dirty_vars": set()})
                value = wrapped
            data[key] = value
        path.write_bytes(pickle.dumps(data, protocol=2))
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]


@pytest.mark.parametrize("kind", ["pkl", "npz"])
def test_matches_the_published_smpl_function(smpl_arrays, tmp_path, kind):
    path = tmp_path / f"SMPL_TEST.{kind}"
    if kind == "pkl":
        write_chumpy_pickle(path, smpl_arrays)
    else:
        dense = dict(smpl_arrays, J_regressor=smpl_arrays["J_regressor"].toarray())
        np.savez(path, **dense)
    assert "chumpy" not in sys.modules
    betas = np.linspace(-1, 1, 10)
    model = load_smpl(path, betas=betas)
    assert "chumpy" not in sys.modules
    rng = np.random.default_rng(3)
    pose_y, trans_y = rng.normal(0, 0.4, (24, 3)), rng.normal(0, 1, 3)
    expected_y = reference_smpl(smpl_arrays, betas, pose_y, trans_y)
    joints_y = np.asarray(smpl_arrays["J_regressor"] @ (smpl_arrays["v_template"] + smpl_arrays["shapedirs"] @ betas))
    # The same motion in Z up: rotation vectors and points turn with the frame;
    # trans is the pelvis position.
    pose_z = pose_y @ Y_TO_Z.T
    trans_z = (joints_y[0] + trans_y) @ Y_TO_Z.T
    out = model.forward(torch.tensor(pose_z[None]), torch.tensor(trans_z[None]), np.arange(model.num_vertices))
    np.testing.assert_allclose(out.vertices[0].numpy(), expected_y @ Y_TO_Z.T, atol=1e-9)
    assert model.rest_vertices[:, 2].ptp() > 1.5  # Z is up
    # The numpy path (display, playback), pose blend shapes included; its vertices are float32.
    _, _, verts = model.posed(pose_z[None], trans_z[None], np.arange(model.num_vertices))
    np.testing.assert_allclose(verts[0], expected_y @ Y_TO_Z.T, atol=2e-6)


def test_smpl_vertex_sets_come_from_the_geometric_rule(smpl_arrays, tmp_path):
    path = tmp_path / "m.npz"
    np.savez(path, **dict(smpl_arrays, J_regressor=smpl_arrays["J_regressor"].toarray()))
    model = load_smpl(path)
    heel = model.rest_vertices[model.vertex_sets["left_heel"]]
    toe = model.rest_vertices[model.vertex_sets["left_toe"]]
    assert heel[:, 1].mean() > toe[:, 1].mean()  # the heel behind the toe (facing -Y)


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


@pytest.mark.parametrize(
    "writer, problem",
    [
        (lambda p: p.write_bytes(pickle.dumps(_Evil())), "refusing to load"),
        (lambda p: p.write_bytes(b"not a pickle"), "cannot be read as an SMPL model"),
        (lambda p: p.write_bytes(pickle.dumps({"v_template": np.zeros((3, 3))})), "missing f, J_regressor"),
        (lambda p: p.write_bytes(pickle.dumps([1, 2])), "not an SMPL model"),
    ],
)
def test_bad_smpl_files(tmp_path, writer, problem):
    path = tmp_path / "bad.pkl"
    writer(path)
    with pytest.raises(InputError, match=problem) as info:
        load_smpl(path)
    assert str(path) in str(info.value)


def test_wrong_suffix_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_smpl(tmp_path / "nope.pkl")
    other = tmp_path / "model.json"
    other.write_text("{}")
    with pytest.raises(InputError, match="unsupported SMPL file type"):
        load_smpl(other)
