"""Body models on the 24-joint SMPL skeleton: Anny (default), SMPL (user file),
and a procedural capsule body for tests."""

from __future__ import annotations

from pathlib import Path

from hps_core.body.anny_model import PHENOTYPE_KEYS, load_anny
from hps_core.body.capsule import make_capsule_body
from hps_core.body.model import BodyModel, BodyOutput, lbs
from hps_core.body.skeleton import JOINT_NAMES, PARENTS, VERTEX_SET_NAMES
from hps_core.body.smpl_model import load_smpl
from hps_core.body.tpose import tpose_pose
from hps_core.body.vertex_sets import load_vertex_sets
from hps_core.errors import InputError

__all__ = [
    "BodyModel",
    "BodyOutput",
    "lbs",
    "JOINT_NAMES",
    "PARENTS",
    "VERTEX_SET_NAMES",
    "tpose_pose",
    "load_body_model",
]

BODY_MODELS = ("anny", "smpl", "capsule")


def load_body_model(body) -> BodyModel:
    """The body model a :class:`hps_core.config.BodySection` asks for."""

    if body.model not in BODY_MODELS:
        raise InputError("body.model", f"unknown body model {body.model!r} (known: {', '.join(BODY_MODELS)})")
    if body.model == "anny":
        for key in PHENOTYPE_KEYS:
            value = getattr(body, key)
            if not 0.0 <= value <= 1.0:
                raise InputError(f"body.{key}", f"Anny phenotype values lie in [0, 1], got {value}")
        model = load_anny({k: getattr(body, k) for k in PHENOTYPE_KEYS})
    elif body.model == "smpl":
        if not body.smpl_file:
            raise InputError(
                "body.smpl_file",
                "body.model = smpl needs your own SMPL model file (.pkl or .npz); the product does not ship SMPL",
            )

        model = load_smpl(Path(body.smpl_file).expanduser(), betas=body.betas)
    else:
        model = make_capsule_body()
    if body.vertex_sets:
        model.vertex_sets = load_vertex_sets(Path(body.vertex_sets).expanduser(), model.name, model.num_vertices)
    return model
