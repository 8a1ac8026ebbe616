"""Anny (PyPI ``anny``: Apache-2.0 code, CC0 MakeHuman assets) folded onto the
24-joint skeleton.

Rest pose: Anny's own rest pose, an A-pose (arms about 45 degrees down, legs
slightly apart), Z up, metres, facing -Y. :func:`hps_core.body.tpose.tpose_pose`
gives the pose that brings it into a T-pose.

Folding: each of the 24 joints is one Anny bone, or a group of sibling bones
(the five toes for ``*_foot``, the four fingers for ``*_hand``) whose joint
lies at the mean of their heads. Every other bone's skin weights are summed into
its nearest mapped ancestor. Anny's reference bone orientations are disabled,
so a zero pose is the rest pose, and local rotations are in world-aligned axes
(Anny's ``local-ref`` parameterization): SMPL semantics.

The default phenotype (every value 0.5) ships folded, as package data
(``hps_core/body/data/anny_default.npz``, about 0.5 MB; ``scripts/make_anny_default.py``
regenerates it and a test checks it against a fresh fold), so the default body needs
neither Anny nor torch: a Blender whose Python has only numpy loads it. Any other
phenotype is built from Anny, which takes a minute or more the first time (Anny caches to
``ANNY_CACHE_DIR``); the folded model is then cached as a small ``.npz`` under
``~/.cache/hps/body``, and later loads need not import Anny at all.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from importlib import metadata
from pathlib import Path

import numpy as np

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from hps_core.body.vertex_sets import SHIPPED_DIR, load_vertex_sets
from hps_core.cache import cache_dir
from hps_core.errors import InputError

FOLD_VERSION = 1
PHENOTYPE_KEYS = ("gender", "age", "muscle", "weight", "height", "proportions")
DEFAULT_PHENOTYPE = {k: 0.5 for k in PHENOTYPE_KEYS}
# The folded model at DEFAULT_PHENOTYPE, shipped with the package.
SHIPPED_DEFAULT = Path(__file__).resolve().parent / "data" / "anny_default.npz"


def _sided(names: list[str], side: str) -> list[str]:
    return [f"{n}.{side}" for n in names]


TOES = ["toe1-1", "toe2-1", "toe3-1", "toe4-1", "toe5-1"]
FINGERS = ["finger2-1", "finger3-1", "finger4-1", "finger5-1"]

# SMPL joint -> the Anny bone(s) that define it.
JOINT_BONES: dict[str, list[str]] = {
    "pelvis": ["root"],
    "left_hip": ["upperleg01.L"],
    "right_hip": ["upperleg01.R"],
    "spine1": ["spine04"],
    "left_knee": ["lowerleg01.L"],
    "right_knee": ["lowerleg01.R"],
    "spine2": ["spine02"],
    "left_ankle": ["foot.L"],
    "right_ankle": ["foot.R"],
    "spine3": ["spine01"],
    "left_foot": _sided(TOES, "L"),
    "right_foot": _sided(TOES, "R"),
    "neck": ["neck01"],
    "left_collar": ["clavicle.L"],
    "right_collar": ["clavicle.R"],
    "head": ["head"],
    "left_shoulder": ["upperarm01.L"],
    "right_shoulder": ["upperarm01.R"],
    "left_elbow": ["lowerarm01.L"],
    "right_elbow": ["lowerarm01.R"],
    "left_wrist": ["wrist.L"],
    "right_wrist": ["wrist.R"],
    "left_hand": _sided(FINGERS, "L"),
    "right_hand": _sided(FINGERS, "R"),
}


def bone_to_joint(bone_labels: list[str], bone_parents: list[int]) -> np.ndarray:
    """(B,) the joint each Anny bone moves with: its own if mapped, else its nearest
    mapped ancestor's. Checks that the fold reproduces the SMPL hierarchy."""
    mapped = {bone: JOINT_NAMES.index(j) for j, bones in JOINT_BONES.items() for bone in bones}
    missing = set(mapped) - set(bone_labels)
    if missing:
        raise RuntimeError(f"this anny version lacks the bones {sorted(missing)}")
    out = np.full(len(bone_labels), -1, dtype=np.int64)
    for b, label in enumerate(bone_labels):  # parents precede children in Anny's rig
        out[b] = mapped[label] if label in mapped else out[bone_parents[b]]
    for label, j in mapped.items():
        b = bone_labels.index(label)
        if j != 0:
            parent_joint = out[bone_parents[b]]
            if parent_joint != PARENTS[j]:
                raise RuntimeError(
                    f"bone {label} folds under {JOINT_NAMES[parent_joint]}, "
                    f"but {JOINT_NAMES[j]}'s parent is {JOINT_NAMES[PARENTS[j]]}"
                )
    return out


def phenotype_dict(phenotype: dict | None) -> dict[str, float]:
    phenotype = dict(phenotype or {})
    unknown = set(phenotype) - set(PHENOTYPE_KEYS)
    if unknown:
        raise ValueError(f"unknown Anny phenotype keys {sorted(unknown)}")
    return {k: float(phenotype.get(k, 0.5)) for k in PHENOTYPE_KEYS}


def make_anny(skinning_method: str = "lbs"):
    """Anny's own model, with its reference bone orientations disabled (see module doc)."""
    import anny  # anny: heavy, only to build a model  # noqa: PLC0415

    model = anny.Anny(skinning_method=skinning_method)
    model.reference_bone_orientations = None
    return model


def fold_anny(anny_model, phenotype: dict[str, float]) -> BodyModel:
    import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

    labels = list(anny_model.bone_labels)
    b2j = bone_to_joint(labels, list(anny_model.bone_parents))
    with torch.no_grad():
        out = anny_model(
            None, phenotype_kwargs={k: torch.tensor([v], dtype=anny_model.dtype) for k, v in phenotype.items()}
        )
    rest_vertices = out["rest_vertices"][0].double().numpy()
    heads = out["rest_bone_poses"][0, :, :3, 3].double().numpy()
    rest_joints = np.stack([heads[[labels.index(b) for b in JOINT_BONES[name]]].mean(axis=0) for name in JOINT_NAMES])

    bone_w = anny_model.vertex_bone_weights.double().numpy()
    bone_i = anny_model.vertex_bone_indices.long().numpy()
    dense = np.zeros((len(rest_vertices), NUM_JOINTS))
    np.add.at(dense, (np.repeat(np.arange(len(bone_i)), bone_i.shape[1]), b2j[bone_i].ravel()), bone_w.ravel())
    dense /= dense.sum(axis=1, keepdims=True)
    k = int((dense > 0).sum(axis=1).max())
    # A stable sort: the joints of equal weight (the zeros past a vertex's last joint) keep their
    # index order on every CPU (numpy's default sort orders ties differently with AVX-512).
    skin_joints = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    skin_weights = np.take_along_axis(dense, skin_joints, axis=1)

    faces = anny_model.faces.long().numpy()
    if faces.shape[1] != 3:
        faces = anny_model.get_triangular_faces().numpy()
    return BodyModel(
        name="anny",
        rest_vertices=rest_vertices,
        faces=faces.astype(np.int64),
        rest_joints=rest_joints,
        skin_joints=skin_joints.astype(np.int64),
        skin_weights=skin_weights,
        meta={
            "anny_version": metadata.version("anny"),
            "phenotype": phenotype,
            "fold_version": FOLD_VERSION,
            "rest_pose": "A-pose",
        },
    )


def load_anny(phenotype: dict | None = None, vertex_sets: dict | None = None) -> BodyModel:
    """The folded Anny model at ``phenotype``: the shipped file for the default phenotype,
    else from the cache or built (and cached)."""

    phen = phenotype_dict(phenotype)
    if phen == DEFAULT_PHENOTYPE:
        model = BodyModel.load_npz(SHIPPED_DEFAULT)
    else:
        model = _cached_fold(phen)
    model.vertex_sets = (
        vertex_sets
        if vertex_sets is not None
        else load_vertex_sets(SHIPPED_DIR / "anny.json", "anny", model.num_vertices)
    )
    return model


def _cached_fold(phen: dict[str, float]) -> BodyModel:
    try:
        version = metadata.version("anny")
    except metadata.PackageNotFoundError:
        raise InputError(
            "body",
            f"Anny's phenotype {phen} is not the shipped default: building it needs the "
            "`anny` package (and torch), which this Python lacks. Run it in the hps engine "
            "(`make install`), or keep the default phenotype (every value 0.5)",
        ) from None
    key = hashlib.sha256(json.dumps([phen, FOLD_VERSION], sort_keys=True).encode()).hexdigest()[:12]
    path = cache_dir("body") / f"anny-{version}-{key}.npz"
    if path.exists():
        try:
            return BodyModel.load_npz(path)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            pass  # a damaged or outdated cache entry: rebuild it
    model = fold_anny(make_anny(), phen)
    model.save_npz(path)
    return model
