"""The folded Anny model against Anny's own forward pass, and its vertex sets."""

import os
import subprocess
import sys

import numpy as np
import pytest
import roma
import torch
from helpers import ROOT

from hps_core.body import tpose_pose
from hps_core.body.anny_model import JOINT_BONES, bone_to_joint
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import JOINT_NAMES


def anny_deltas(anny_model, rest_joints, pose, trans):
    """Anny 'local-ref' delta transforms (T, B, 4, 4) that pose its 104 bones as the
    24-joint ``pose`` does: a mapped bone turns by its joint's rotation about the
    joint (a translation for the grouped toes and fingers), every other bone keeps
    its rest relation to its parent."""
    labels = list(anny_model.bone_labels)
    rot = roma.rotvec_to_rotmat(pose)
    heads = anny_model(None)["rest_bone_poses"][0, :, :3, 3]
    joints = torch.as_tensor(rest_joints)
    deltas = torch.eye(4, dtype=torch.float64).repeat(len(pose), len(labels), 1, 1)
    for j, name in enumerate(JOINT_NAMES):
        for bone in JOINT_BONES[name]:
            b = labels.index(bone)
            deltas[:, b, :3, :3] = rot[:, j]
            deltas[:, b, :3, 3] = (
                trans if j == 0 else (rot[:, j] - torch.eye(3, dtype=torch.float64)) @ (heads[b] - joints[j])
            )
    return deltas


def test_matches_annys_own_forward(anny_body, anny_reference):
    g = torch.Generator().manual_seed(0)
    pose = torch.randn(6, 24, 3, generator=g, dtype=torch.float64) * 0.5
    trans = torch.randn(6, 3, generator=g, dtype=torch.float64)
    ours = anny_body.forward(pose, trans, np.arange(anny_body.num_vertices))
    with torch.no_grad():
        theirs = anny_reference(
            anny_deltas(anny_reference, anny_body.rest_joints, pose, trans), pose_parameterization="local-ref"
        )
    err = (ours.vertices - theirs["vertices"]).norm(dim=-1)
    assert err.max().item() < 1e-6  # metres; the target is < 1 mm
    labels = list(anny_reference.bone_labels)
    heads = theirs["bone_poses"][..., :3, 3]
    for j, name in enumerate(JOINT_NAMES):
        group = [labels.index(b) for b in JOINT_BONES[name]]
        np.testing.assert_allclose(ours.joints[:, j].numpy(), heads[:, group].mean(dim=1).numpy(), atol=1e-9)


def test_fold_keeps_the_smpl_hierarchy_and_every_bone(anny_reference):
    b2j = bone_to_joint(list(anny_reference.bone_labels), list(anny_reference.bone_parents))
    assert (b2j >= 0).all()
    labels = list(anny_reference.bone_labels)
    assert JOINT_NAMES[b2j[labels.index("spine05")]] == "pelvis"
    assert JOINT_NAMES[b2j[labels.index("toe3-3.L")]] == "left_foot"
    assert JOINT_NAMES[b2j[labels.index("metacarpal2.R")]] == "right_wrist"
    assert JOINT_NAMES[b2j[labels.index("eye.L")]] == "head"


def test_subset_equals_full(anny_body):
    g = torch.Generator().manual_seed(1)
    pose = torch.randn(3, 24, 3, generator=g) * 0.4
    trans = torch.randn(3, 3, generator=g)
    ids = anny_body.vertex_set_ids()
    full = anny_body.forward(pose, trans, np.arange(anny_body.num_vertices))
    sub = anny_body.forward(pose, trans, ids)
    np.testing.assert_allclose(sub.vertices.numpy(), full.vertices.numpy()[:, ids], atol=1e-5)


def test_gradcheck(anny_body):
    g = torch.Generator().manual_seed(2)
    pose = (torch.randn(1, 24, 3, generator=g, dtype=torch.float64) * 0.4).requires_grad_()
    trans = torch.randn(1, 3, generator=g, dtype=torch.float64).requires_grad_()
    ids = anny_body.vertex_set_ids()[::25]
    assert torch.autograd.gradcheck(
        lambda p, t: anny_body.forward(p, t, ids).vertices, (pose, trans), eps=1e-6, atol=1e-5
    )


def test_rest_pose_convention(anny_body):
    v, j = anny_body.rest_vertices, anny_body.rest_joints
    height = v[:, 2].max() - v[:, 2].min()
    assert 1.45 < height < 1.95  # metres, Z up
    assert j[J["head"], 2] > j[J["pelvis"], 2] > j[J["left_ankle"], 2]
    assert j[J["left_hip"], 0] > 0 > j[J["right_hip"], 0]  # left is +X
    assert j[J["left_foot"], 1] < j[J["left_ankle"], 1]  # facing -Y: toes ahead of the ankle
    # A-pose: the arms hang about 45 degrees below horizontal.
    arm = j[J["left_wrist"]] - j[J["left_shoulder"]]
    angle = np.degrees(np.arctan2(-arm[2], arm[0]))
    assert 30 < angle < 60
    assert anny_body.meta["rest_pose"] == "A-pose"


def test_tpose(anny_body):
    pose = torch.as_tensor(tpose_pose(anny_body.rest_joints)[None])
    j = anny_body.forward(pose, torch.zeros(1, 3, dtype=torch.float64)).joints[0].numpy()
    for side, sign in (("left", 1), ("right", -1)):
        for a, b, direction in (
            ("shoulder", "elbow", [sign, 0, 0]),
            ("elbow", "wrist", [sign, 0, 0]),
            ("hip", "knee", [0, 0, -1]),
            ("knee", "ankle", [0, 0, -1]),
        ):
            d = j[J[f"{side}_{b}"]] - j[J[f"{side}_{a}"]]
            cos = d @ direction / np.linalg.norm(d)
            assert np.degrees(np.arccos(min(1.0, cos))) < 0.5, (side, a, b)


@pytest.mark.parametrize("side, sign", [("left", 1), ("right", -1)])
def test_heel_and_toe_sets_are_anatomical(anny_body, side, sign):
    from hps_core.body.vertex_sets import foot_frame

    m = anny_body
    v = m.rest_vertices
    heel, toe = m.vertex_sets[f"{side}_heel"], m.vertex_sets[f"{side}_toe"]
    foot, s, axis = foot_frame(m, side)
    s_of = dict(zip(foot, s))
    assert set(heel) <= set(foot) and set(toe) <= set(foot)
    assert not set(heel) & set(toe)
    lowest = v[foot, 2].min()
    # The lowest vertices of the foot ...
    assert v[heel, 2].max() < lowest + 0.02 and v[toe, 2].max() < lowest + 0.02
    # ... the heel at the back, the toe at the front, along the foot's axis.
    length = s.max() - s.min()
    assert max(s_of[i] for i in heel) < s.min() + 0.35 * length
    assert min(s_of[i] for i in toe) > s.max() - 0.45 * length
    assert (np.sign(v[heel, 0]) == sign).all() and (np.sign(v[toe, 0]) == sign).all()
    # The back-most low point of the foot is in the heel set.
    low = foot[v[foot, 2] < lowest + 0.01]
    assert low[np.argmin([s_of[i] for i in low])] in set(heel)


def test_hip_set_is_the_buttocks(anny_body):
    m = anny_body
    v, j = m.rest_vertices, m.rest_joints
    hips = v[m.vertex_sets["hips"]]
    assert (hips[:, 1] > j[J["pelvis"], 1]).all()  # behind the pelvis (the body faces -Y)
    assert (hips[:, 2] < j[J["pelvis"], 2]).all()
    assert (hips[:, 2] > j[J["left_knee"], 2]).all()
    left, right = (hips[:, 0] > 0).sum(), (hips[:, 0] < 0).sum()
    assert left > 20 and abs(left - right) <= 0.1 * (left + right)


def test_shipped_sets_follow_the_geometric_rule(anny_body):
    from hps_core.body.vertex_sets import derive_contact_sets

    derived = derive_contact_sets(anny_body)
    for name, ids in anny_body.vertex_sets.items():
        np.testing.assert_array_equal(ids, derived[name], err_msg=name)


def test_the_shipped_default_is_a_fresh_fold(anny_reference):
    from hps_core.body.anny_model import DEFAULT_PHENOTYPE, SHIPPED_DEFAULT, fold_anny
    from hps_core.body.model import BodyModel

    shipped = BodyModel.load_npz(SHIPPED_DEFAULT)
    fresh = fold_anny(anny_reference, dict(DEFAULT_PHENOTYPE))
    assert shipped.name == fresh.name == "anny" and shipped.meta == fresh.meta
    for key in ("faces", "skin_joints", "parents"):
        np.testing.assert_array_equal(getattr(shipped, key), getattr(fresh, key), err_msg=key)
    for key in ("rest_vertices", "rest_joints", "skin_weights"):
        np.testing.assert_allclose(getattr(shipped, key), getattr(fresh, key), rtol=0, atol=1e-9, err_msg=key)
    assert SHIPPED_DEFAULT.stat().st_size < 1_000_000


# A Python with numpy and nothing else of the engine: what a Blender binary has.
NUMPY_ONLY = (
    "import sys\n"
    "for name in ('torch', 'roma', 'anny', 'scipy', 'cv2', 'pycolmap', 'trimesh'):\n"
    "    sys.modules[name] = None  # an import of it fails\n"
)


def test_the_default_body_loads_and_poses_without_anny_or_torch(anny_body, tmp_path):
    code = NUMPY_ONLY + (
        "import numpy as np\n"
        "from hps_core.body.anny_model import load_anny\n"
        "m = load_anny()\n"
        "pose = np.zeros((2, 24, 3)); pose[1, 18] = [0, 0, 1.0]\n"
        "joints, rots, verts = m.posed(pose, np.zeros((2, 3)), m.vertex_set_ids())\n"
        "print(m.num_vertices, verts.shape[1])\n"
    )
    env = {**os.environ, "HPS_CACHE_DIR": str(tmp_path / "empty-cache")}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120, env=env
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [str(anny_body.num_vertices), str(len(anny_body.vertex_set_ids()))]
    assert not (tmp_path / "empty-cache" / "body").exists() or not any((tmp_path / "empty-cache" / "body").iterdir())


def test_another_phenotype_needs_anny(monkeypatch):
    from importlib import metadata

    from hps_core.body.anny_model import load_anny
    from hps_core.errors import InputError

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", missing)
    with pytest.raises(InputError, match="needs the `anny` package"):
        load_anny({"height": 0.9})


def test_phenotype_changes_the_body(anny_reference):
    from hps_core.body.anny_model import fold_anny, phenotype_dict

    tall = fold_anny(anny_reference, phenotype_dict({"height": 1.0}))
    short = fold_anny(anny_reference, phenotype_dict({"height": 0.0}))
    stature = lambda m: np.ptp(m.rest_vertices[:, 2])  # noqa: E731
    assert stature(tall) > stature(short) + 0.1
    with pytest.raises(ValueError, match="unknown Anny phenotype"):
        phenotype_dict({"shoe_size": 0.5})


def test_damaged_cache_is_rebuilt(anny_body, monkeypatch, tmp_path):
    from hps_core.body.anny_model import load_anny

    monkeypatch.setenv("HPS_CACHE_DIR", str(tmp_path))
    first = load_anny({"height": 0.6})  # another phenotype than the shipped default: built, then cached
    (entry,) = (tmp_path / "body").glob("anny-*.npz")
    entry.write_bytes(b"truncated")
    again = load_anny({"height": 0.6})
    np.testing.assert_array_equal(again.rest_vertices, first.rest_vertices)
    assert np.ptp(first.rest_vertices[:, 2]) > np.ptp(anny_body.rest_vertices[:, 2])
