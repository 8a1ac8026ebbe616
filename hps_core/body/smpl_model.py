"""SMPL from a user-supplied model file (``.pkl`` or ``.npz``). Never shipped.

The official pickles hold chumpy arrays; they load here without chumpy: a
restricted unpickler turns every chumpy object into its plain array. SMPL is Y
up; it is rotated into the world's Z up (x, y, z) -> (x, -z, y), which leaves it
facing -Y like every body model here. Its pose blend shapes are rotated with it,
so the Z-up model is the same function as the original.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import NUM_JOINTS, PARENTS
from hps_core.body.vertex_sets import derive_contact_sets
from hps_core.errors import InputError

# Y up to Z up.
Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
MAX_WEIGHTS = 8
REQUIRED = ("v_template", "f", "J_regressor", "weights", "kintree_table")


class _ChumpyArray:
    """Stands in for chumpy objects while unpickling; keeps their state."""

    def __init__(self, *args, **kwargs):
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def array(self) -> np.ndarray:
        state = self.state
        if isinstance(state, dict):
            for key in ("x", "_x", "a"):
                if key in state:
                    return np.asarray(state[key])
            arrays = [v for v in state.values() if isinstance(v, np.ndarray)]
            if len(arrays) == 1:
                return arrays[0]
        raise ValueError("a chumpy object without a plain array inside")


class _SmplUnpickler(pickle.Unpickler):
    ALLOWED_PREFIXES = ("numpy", "scipy.sparse", "copy_reg", "copyreg", "__builtin__", "builtins", "_codecs")

    def find_class(self, module, name):
        if module.startswith("chumpy"):
            return _ChumpyArray
        if module.startswith(self.ALLOWED_PREFIXES):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a model file")


def _plain(value):
    if isinstance(value, _ChumpyArray):
        return value.array()
    if hasattr(value, "toarray"):  # scipy.sparse
        return value.toarray()
    return np.asarray(value)


def read_smpl_file(path: Path) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "SMPL model file does not exist")
    try:
        if path.suffix == ".npz":
            # No pickles inside .npz files: plain arrays only.
            with np.load(path, allow_pickle=False) as z:
                raw = {k: z[k] for k in z.files if k in REQUIRED + ("shapedirs", "posedirs")}
        elif path.suffix == ".pkl":
            with open(path, "rb") as fh:
                raw = _SmplUnpickler(fh, encoding="latin1").load()
        else:
            raise InputError(path, f"unsupported SMPL file type {path.suffix!r} (expected .pkl or .npz)")
    except InputError:
        raise
    except Exception as exc:
        raise InputError(path, f"cannot be read as an SMPL model: {exc}") from None
    if not isinstance(raw, dict):
        raise InputError(path, "not an SMPL model (expected a dictionary of arrays)")
    missing = [k for k in REQUIRED if k not in raw]
    if missing:
        raise InputError(path, f"not an SMPL model: missing {', '.join(missing)}")
    try:
        return {k: _plain(v) for k, v in raw.items() if k in REQUIRED + ("shapedirs", "posedirs")}
    except ValueError as exc:
        raise InputError(path, f"cannot be read as an SMPL model: {exc}") from None


def load_smpl(path: Path, betas=(), vertex_sets: dict | None = None) -> BodyModel:
    """An SMPL model at shape ``betas``, in the world's Z-up convention."""

    path = Path(path)
    d = read_smpl_file(path)
    v = d["v_template"].astype(np.float64)
    n = len(v)
    kintree = d["kintree_table"].astype(np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(path, f"v_template must be (V, 3), got {v.shape}")
    if kintree.shape != (2, NUM_JOINTS) or not np.array_equal(
        np.where(kintree[0] > NUM_JOINTS, -1, kintree[0])[1:], PARENTS[1:]
    ):
        raise InputError(path, "kintree_table is not the 24-joint SMPL hierarchy")
    weights = d["weights"].astype(np.float64)
    if weights.shape != (n, NUM_JOINTS):
        raise InputError(path, f"weights must be ({n}, 24), got {weights.shape}")
    betas = np.asarray(betas, dtype=np.float64)
    if len(betas):
        shapedirs = d.get("shapedirs")
        if shapedirs is None or shapedirs.shape[:2] != (n, 3) or shapedirs.shape[2] < len(betas):
            raise InputError(path, f"has no shape space for {len(betas)} betas")
        v = v + shapedirs[:, :, : len(betas)] @ betas
    regressor = d["J_regressor"].astype(np.float64)
    if regressor.shape != (NUM_JOINTS, n):
        raise InputError(path, f"J_regressor must be (24, {n}), got {regressor.shape}")
    joints = regressor @ v

    posedirs = d.get("posedirs")
    if posedirs is not None:
        if posedirs.shape != (n, 3, 9 * (NUM_JOINTS - 1)):
            raise InputError(path, f"posedirs must be ({n}, 3, 207), got {posedirs.shape}")
        # Offsets rotate with the mesh; the pose feature (R - I) of a Z-up rotation R is
        # C^T (R - I) C in SMPL's frame, a linear map kron(C^T, C^T) on the row-major 3x3.
        c = Y_TO_Z
        feature_map = np.kron(c.T, c.T)  # (9, 9): y-up feature = feature_map @ z-up feature
        basis = posedirs.reshape(n, 3, NUM_JOINTS - 1, 9) @ feature_map
        posedirs = np.einsum("ab,nbjk->najk", c, basis).reshape(n, 3, -1)

    k = int(min(MAX_WEIGHTS, max(1, (weights > 1e-6).sum(axis=1).max())))
    skin_joints = np.argsort(-weights, axis=1)[:, :k]
    skin_weights = np.take_along_axis(weights, skin_joints, axis=1)
    skin_weights /= skin_weights.sum(axis=1, keepdims=True)
    model = BodyModel(
        name="smpl",
        rest_vertices=v @ Y_TO_Z.T,
        faces=d["f"].astype(np.int64),
        rest_joints=joints @ Y_TO_Z.T,
        skin_joints=skin_joints.astype(np.int64),
        skin_weights=skin_weights,
        pose_blendshapes=posedirs,
        meta={"source": str(path), "betas": betas.tolist(), "rest_pose": "T-pose"},
    )
    model.vertex_sets = vertex_sets if vertex_sets is not None else derive_contact_sets(model)
    return model
