"""The body-model interface and its skinning function.

World convention: Z up, metres, the body facing -Y in its rest pose, its left
side towards +X. ``trans`` is the world position of the pelvis joint, so a
result means the same thing whatever body model produced it.

Two skinning paths of one model: :func:`lbs` in torch, differentiable, for the fit
(:meth:`BodyModel.forward`), and :func:`lbs_numpy`, for display, playback and evaluation
(:meth:`BodyModel.posed`). The numpy path lets a Blender whose Python has numpy and
nothing else load, pose and show a body: this module imports torch only when
:meth:`BodyModel.forward` runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from hps_core.atomic import atomic_path
from hps_core.body.skeleton import NUM_JOINTS, PARENTS, VERTEX_SET_NAMES
from hps_core.geometry.rotations import rotvec_to_matrix

if TYPE_CHECKING:
    import torch

# Bump when the layout of the cached .npz changes.
NPZ_FORMAT = 1


class BodyOutput(NamedTuple):
    joints: torch.Tensor  # (T, 24, 3) world joint positions
    rotations: torch.Tensor  # (T, 24, 3, 3) world joint rotations
    vertices: torch.Tensor  # (T, N, 3) the requested vertices, in the requested order


def lbs(
    rotations: torch.Tensor,
    trans: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: np.ndarray,
    rest_vertices: torch.Tensor,
    weights: torch.Tensor,
    vertex_offsets: torch.Tensor | None = None,
) -> BodyOutput:
    """Linear blend skinning on the 24-joint chain.

    Args:
        rotations: (T, 24, 3, 3) local joint rotations, each relative to the rest
            pose and expressed in world-aligned axes (SMPL semantics).
        trans: (T, 3) world position of the root joint.
        rest_joints: (24, 3) rest joint positions.
        parents: (24,) parent index per joint, -1 for the root; parents precede children.
        rest_vertices: (N, 3) rest positions of the vertices to skin.
        weights: (N, 24) skin weights of those vertices (rows sum to 1).
        vertex_offsets: optional (T, N, 3) pose-dependent rest offsets (SMPL's pose blend shapes).
    Returns:
        BodyOutput with joints (T, 24, 3), rotations (T, 24, 3, 3), vertices (T, N, 3).
    """
    import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

    rel = rest_joints - rest_joints[torch.as_tensor(np.maximum(parents, 0))]
    glob_rot: list[torch.Tensor] = []
    glob_pos: list[torch.Tensor] = []
    # A loop over the 24 joints (not over frames): each step is one batched product.
    for j, p in enumerate(parents):
        if p < 0:
            glob_rot.append(rotations[:, j])
            glob_pos.append(trans)
        else:
            glob_rot.append(glob_rot[p] @ rotations[:, j])
            glob_pos.append(glob_pos[p] + glob_rot[p] @ rel[j])
    rot = torch.stack(glob_rot, dim=1)
    joints = torch.stack(glob_pos, dim=1)
    # The skinning transform of joint j maps x to rot_j (x - J_j) + joints_j.
    t = joints - (rot @ rest_joints[..., None])[..., 0]
    transforms = torch.cat([rot, t[..., None]], dim=-1)  # (T, 24, 3, 4)
    n_frames, n_verts = rot.shape[0], rest_vertices.shape[0]
    if vertex_offsets is None:
        # v_i = sum_{j,k} T_j[i, k] (w_j x~_k): one (3T, 96) x (96, N) product, fast on CPU.
        homogeneous = torch.cat([rest_vertices, rest_vertices.new_ones(n_verts, 1)], dim=1)
        basis = (weights[:, :, None] * homogeneous[:, None, :]).reshape(n_verts, 4 * weights.shape[1])  # (N, 96)
        rows = transforms.permute(0, 2, 1, 3).reshape(n_frames * 3, 4 * transforms.shape[1])  # (3T, 96)
        vertices = (rows @ basis.T).reshape(n_frames, 3, n_verts).transpose(1, 2)
    else:
        blended = torch.einsum("nj,tjab->tnab", weights, transforms)
        v = rest_vertices + vertex_offsets
        vertices = (blended[..., :3] * v[..., None, :]).sum(-1) + blended[..., 3]
    return BodyOutput(joints=joints, rotations=rot, vertices=vertices)


def lbs_numpy(
    rotations: np.ndarray,
    trans: np.ndarray,
    rest_joints: np.ndarray,
    parents: np.ndarray,
    rest_vertices: np.ndarray,
    weights: np.ndarray,
    vertex_offsets: np.ndarray | None = None,
):
    """:func:`lbs` in numpy (float64), for display and evaluation, where nothing is
    differentiated. Same arguments and shapes as :func:`lbs`; returns (joints (T, 24, 3),
    rotations (T, 24, 3, 3), vertices (T, N, 3)) as arrays."""
    rel = rest_joints - rest_joints[np.maximum(parents, 0)]
    n_frames = len(rotations)
    rot = np.empty((n_frames, len(parents), 3, 3))
    joints = np.empty((n_frames, len(parents), 3))
    for j, p in enumerate(parents):
        if p < 0:
            rot[:, j], joints[:, j] = rotations[:, j], trans
        else:
            rot[:, j] = rot[:, p] @ rotations[:, j]
            joints[:, j] = joints[:, p] + rot[:, p] @ rel[j]
    t = joints - (rot @ rest_joints[..., None])[..., 0]
    transforms = np.concatenate([rot, t[..., None]], axis=-1)  # (T, 24, 3, 4)
    n_verts = len(rest_vertices)
    if vertex_offsets is None:
        homogeneous = np.concatenate([rest_vertices, np.ones((n_verts, 1))], axis=1)
        basis = (weights[:, :, None] * homogeneous[:, None, :]).reshape(n_verts, 4 * weights.shape[1])  # (N, 96)
        rows = transforms.transpose(0, 2, 1, 3).reshape(n_frames * 3, 4 * len(parents))  # (3T, 96)
        vertices = (rows @ basis.T).reshape(n_frames, 3, n_verts).transpose(0, 2, 1)
    else:
        blended = np.einsum("nj,tjab->tnab", weights, transforms)
        v = rest_vertices + vertex_offsets
        vertices = (blended[..., :3] * v[..., None, :]).sum(-1) + blended[..., 3]
    return joints, rot, vertices


def _check_motion(pose, trans) -> None:
    if pose.ndim != 3 or tuple(pose.shape[1:]) != (NUM_JOINTS, 3):
        raise ValueError(f"pose must be (T, 24, 3), got {tuple(pose.shape)}")
    if tuple(trans.shape) != (pose.shape[0], 3):
        raise ValueError(f"trans must be (T, 3) with T={pose.shape[0]}, got {tuple(trans.shape)}")


def _vertex_ids(vertex_ids) -> np.ndarray:
    return np.zeros(0, dtype=np.int64) if vertex_ids is None else np.asarray(vertex_ids, dtype=np.int64)


@dataclass
class BodyModel:
    """A skinned body on the 24-joint SMPL skeleton.

    Attributes:
        name: the backend ("anny", "smpl", "capsule").
        rest_vertices: (V, 3) rest-pose vertices.
        faces: (F, 3) triangles.
        rest_joints: (24, 3) rest joint positions.
        skin_joints: (V, K) joint index of each of a vertex's K weights.
        skin_weights: (V, K) those weights; rows sum to 1, unused slots are 0.
        vertex_sets: name -> vertex indices, for the contact sets in VERTEX_SET_NAMES.
        pose_blendshapes: optional (V, 3, 207) offsets per entry of (R_j - I), j = 1..23.
        meta: where the model came from (source file, phenotype, version).
    """

    name: str
    rest_vertices: np.ndarray
    faces: np.ndarray
    rest_joints: np.ndarray
    skin_joints: np.ndarray
    skin_weights: np.ndarray
    vertex_sets: dict[str, np.ndarray] = field(default_factory=dict)
    pose_blendshapes: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    parents: np.ndarray = field(default_factory=lambda: PARENTS.copy())
    _tensors: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v = len(self.rest_vertices)
        assert self.rest_vertices.shape == (v, 3)
        assert self.rest_joints.shape == (NUM_JOINTS, 3)
        assert self.skin_joints.shape == self.skin_weights.shape and len(self.skin_joints) == v
        if self.pose_blendshapes is not None:
            assert self.pose_blendshapes.shape == (v, 3, 9 * (NUM_JOINTS - 1))

    @property
    def num_vertices(self) -> int:
        return len(self.rest_vertices)

    def dense_weights(self, vertex_ids: np.ndarray | None = None) -> np.ndarray:
        """(N, 24) skin weights of the given vertices (all when None)."""
        idx = np.arange(self.num_vertices) if vertex_ids is None else np.asarray(vertex_ids)
        out = np.zeros((len(idx), NUM_JOINTS))
        np.add.at(
            out,
            (np.repeat(np.arange(len(idx)), self.skin_joints.shape[1]), self.skin_joints[idx].ravel()),
            self.skin_weights[idx].ravel(),
        )
        return out

    def _tensor(self, key: str, array: np.ndarray, dtype, device) -> torch.Tensor:
        import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

        cache_key = (key, dtype, str(device))
        if cache_key not in self._tensors:
            self._tensors[cache_key] = torch.as_tensor(array, dtype=dtype, device=device)
        return self._tensors[cache_key]

    def _subset(self, ids: np.ndarray, dtype=None, device=None):
        """Rest positions (N, 3) and dense weights (N, 24) of ``ids``: torch tensors of
        ``dtype`` on ``device``, or float64 arrays when ``dtype`` is None. A fit asks for
        the same vertices every step, so the last few subsets are kept."""
        key = ("subset", ids.tobytes(), dtype, str(device))
        if key not in self._tensors:
            subsets = [k for k in self._tensors if k[0] == "subset"]
            for old in subsets[:-3]:
                del self._tensors[old]
            arrays = (self.rest_vertices[ids].astype(np.float64), self.dense_weights(ids))
            if dtype is not None:
                import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

                arrays = tuple(torch.as_tensor(a, dtype=dtype, device=device) for a in arrays)
            self._tensors[key] = arrays
        return self._tensors[key]

    def forward(self, pose: torch.Tensor, trans: torch.Tensor, vertex_ids=None) -> BodyOutput:
        """Differentiable forward pass.

        Args:
            pose: (T, 24, 3) axis-angle per joint, relative to the rest pose.
            trans: (T, 3) world position of the pelvis joint.
            vertex_ids: indices of the vertices to return; None returns none
                (pass ``slice(None)``-like ``np.arange(V)`` for the full mesh).
        Returns:
            joints (T, 24, 3), rotations (T, 24, 3, 3), vertices (T, N, 3).
        """
        import roma  # roma: with torch  # noqa: PLC0415
        import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

        _check_motion(pose, trans)
        dtype, device = pose.dtype, pose.device
        ids = _vertex_ids(vertex_ids.cpu() if isinstance(vertex_ids, torch.Tensor) else vertex_ids)
        rotations = roma.rotvec_to_rotmat(pose)
        rest_vertices, weights = self._subset(ids, dtype, device)
        offsets = None
        if self.pose_blendshapes is not None and len(ids):
            feature = (rotations[:, 1:] - torch.eye(3, dtype=dtype, device=device)).flatten(1)  # (T, 207)
            basis = torch.as_tensor(self.pose_blendshapes[ids], dtype=dtype, device=device)
            offsets = torch.einsum("nck,tk->tnc", basis, feature)
        return lbs(
            rotations,
            trans,
            self._tensor("rest_joints", self.rest_joints, dtype, device),
            self.parents,
            rest_vertices,
            weights,
            offsets,
        )

    __call__ = forward

    def vertex_set_ids(self, names=VERTEX_SET_NAMES) -> np.ndarray:
        """The concatenated vertex indices of the named sets."""
        return np.concatenate([self.vertex_sets[n] for n in names])

    def posed(
        self, pose: np.ndarray, trans: np.ndarray, vertex_ids: np.ndarray | None = None, chunk: int = 4096
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The forward pass over a whole motion in numpy (no torch), ``chunk`` frames at a
        time to bound memory: for display, playback and evaluation.

        Args:
            pose: (T, 24, 3) axis-angle; trans: (T, 3) pelvis positions.
            vertex_ids: the vertices to return (None: none).
        Returns:
            joints (T, 24, 3) and world rotations (T, 24, 3, 3) in float64, and the vertices
            (T, N, 3) in float32 (they are many). Skinned in float64 at the origin and moved
            afterwards (skinning commutes with the root translation), so that world
            coordinates of tens of metres add no noise that differentiating three times
            (jitter) would turn into m/s^3.
        """

        pose = np.asarray(pose, np.float64)
        trans = np.asarray(trans, np.float64)
        _check_motion(pose, trans)
        ids = _vertex_ids(vertex_ids)
        rest_vertices, weights = self._subset(ids)
        n = len(pose)
        chunk = max(1, min(chunk, 4_000_000 // max(1, len(ids))))  # about 100 MB per temporary
        joints = np.empty((n, NUM_JOINTS, 3))
        rots = np.empty((n, NUM_JOINTS, 3, 3))
        verts = np.empty((n, len(ids), 3), np.float32)
        for start in range(0, n, chunk):
            rows = slice(start, start + chunk)
            local = rotvec_to_matrix(pose[rows])
            offsets = None
            if self.pose_blendshapes is not None and len(ids):
                feature = (local[:, 1:] - np.eye(3)).reshape(len(local), -1)  # (t, 207)
                offsets = np.einsum("nck,tk->tnc", self.pose_blendshapes[ids], feature)
            j, r, v = lbs_numpy(
                local,
                np.zeros((len(local), 3)),
                self.rest_joints.astype(np.float64),
                self.parents,
                rest_vertices,
                weights,
                offsets,
            )
            shift = trans[rows, None, :]
            joints[rows], rots[rows], verts[rows] = j + shift, r, v + shift
        return joints, rots, verts

    # -- persistence -----------------------------------------------------------------
    def save_npz(self, path: Path) -> None:

        arrays = dict(
            format=np.array(NPZ_FORMAT),
            name=np.array(self.name),
            rest_vertices=self.rest_vertices,
            faces=self.faces,
            rest_joints=self.rest_joints,
            skin_joints=self.skin_joints,
            skin_weights=self.skin_weights,
            parents=self.parents,
            meta=np.array(json.dumps(self.meta)),
        )
        for k, v in self.vertex_sets.items():
            arrays[f"set_{k}"] = v
        if self.pose_blendshapes is not None:
            arrays["pose_blendshapes"] = self.pose_blendshapes
        with atomic_path(Path(path)) as tmp:
            np.savez_compressed(tmp, **arrays)

    @classmethod
    def load_npz(cls, path: Path) -> BodyModel:

        with np.load(path, allow_pickle=False) as z:
            if int(z["format"]) != NPZ_FORMAT:
                raise ValueError(f"{path}: body-model cache format {int(z['format'])}, expected {NPZ_FORMAT}")
            sets = {k[4:]: z[k] for k in z.files if k.startswith("set_")}
            return cls(
                name=str(z["name"]),
                rest_vertices=z["rest_vertices"],
                faces=z["faces"],
                rest_joints=z["rest_joints"],
                skin_joints=z["skin_joints"],
                skin_weights=z["skin_weights"],
                vertex_sets=sets,
                parents=z["parents"],
                meta=json.loads(str(z["meta"])),
                pose_blendshapes=z["pose_blendshapes"] if "pose_blendshapes" in z.files else None,
            )
