"""The localization database: one HDF5 file with every database image's keypoints,
descriptors and their 3D points, plus the retrieval codebook and global descriptors.

Layout (``format = "hps-localization-db"``, ``version = 1``)::

    /                      attrs: format, version, mode (scan | colmap | sfm), frame
                           (scene | model), extractor (JSON: name and conf), retrieval
                           (JSON: name and conf; vlad when absent), meta (JSON)
    /images/<key>/         one group per image (<key> is the name with "/" as "|")
        keypoints          (N, 2) float32 pixels in the image the features were taken from
        descriptors        (N, D) float16
        points3d           (N, 3) float32 3D point of each keypoint (world frame in scan
                           mode; the COLMAP model's frame otherwise)
        attrs: name, camera (camera.json of that image), cam_to_world (4, 4), stamp
    /retrieval/codebook    (C, D) float32 VLAD codebook, trained on this database
    /retrieval/global      (M, G) float16 global descriptor per image, in /images order (VLAD:
                           G = C * D; NetVLAD: 4096)

Only keypoints with a 3D point are kept: the others cannot take part in a 2D-3D match.
``stamp`` records what an entry was computed from, so a rebuild recomputes only the
images whose inputs changed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from hps_core.atomic import atomic_path
from hps_core.errors import InputError
from hps_core.localization.retrieval import train_codebook, vlad

FORMAT = "hps-localization-db"
VERSION = 1


@dataclass
class DbImage:
    name: str
    keypoints: np.ndarray  # (N, 2) float32
    descriptors: np.ndarray  # (N, D) float16
    points3d: np.ndarray  # (N, 3) float32
    camera: dict
    cam_to_world: np.ndarray  # (4, 4) float64
    stamp: str = ""


@dataclass
class FeatureDatabase:
    mode: str
    frame: str  # "scene": the scan's world frame; "model": a COLMAP model's own frame
    extractor: dict
    images: list[DbImage]
    codebook: np.ndarray | None = None  # (C, D)
    global_descriptors: np.ndarray | None = None  # (M, C * D)
    meta: dict = field(default_factory=dict)
    retrieval: dict = field(default_factory=lambda: {"name": "vlad"})  # how global_descriptors were made

    def finalize(self, codebook_size: int = 64, seed: int = 0, global_descriptors: np.ndarray | None = None) -> None:
        """Train the retrieval codebook on the database and describe every image: by VLAD, or
        with the given (M, G) ``global_descriptors`` of a retrieval that describes the images."""

        desc = np.concatenate(
            [im.descriptors for im in self.images if len(im.descriptors)] or [np.zeros((0, 128), np.float16)]
        ).astype(np.float32)
        size = min(codebook_size, max(1, len(desc) // 20))
        if len(desc) < 2 * size or size < 2:
            raise InputError(
                self.meta.get("source", "database"),
                f"only {len(desc)} keypoints with 3D points in {len(self.images)} images: "
                "too few to build a database (are the photos and the scan of the same scene?)",
            )
        self.codebook = train_codebook(desc, size, seed=seed)
        if global_descriptors is not None:
            if len(global_descriptors) != len(self.images):
                raise ValueError(f"{len(global_descriptors)} global descriptors for {len(self.images)} images")
            self.global_descriptors = np.asarray(global_descriptors, np.float16)
            return
        self.global_descriptors = np.stack(
            [vlad(im.descriptors.astype(np.float32), self.codebook) for im in self.images]
        ).astype(np.float16)

    def save(self, path: Path) -> None:
        """Write atomically (a temp file renamed over ``path``)."""

        if self.codebook is None:
            self.finalize()
        with atomic_path(Path(path)) as tmp, h5py.File(tmp, "w") as f:
            f.attrs.update(
                format=FORMAT,
                version=VERSION,
                mode=self.mode,
                frame=self.frame,
                extractor=json.dumps(self.extractor),
                retrieval=json.dumps(self.retrieval),
                meta=json.dumps(self.meta),
            )
            group = f.create_group("images")
            for im in self.images:
                g = group.create_group(im.name.replace("/", "|"))
                g.create_dataset("keypoints", data=im.keypoints.astype(np.float32))
                g.create_dataset("descriptors", data=im.descriptors.astype(np.float16))
                g.create_dataset("points3d", data=im.points3d.astype(np.float32))
                g.attrs.update(name=im.name, camera=json.dumps(im.camera), cam_to_world=im.cam_to_world, stamp=im.stamp)
            f.create_dataset("retrieval/codebook", data=self.codebook)
            f.create_dataset("retrieval/global", data=self.global_descriptors)
            f.create_dataset(
                "retrieval/names",
                data=np.array([im.name for im in self.images], dtype=object),
                dtype=h5py.string_dtype(),
            )

    @classmethod
    def load(cls, path: Path) -> FeatureDatabase:

        path = Path(path)
        if not path.is_file():
            raise InputError(path, "localization database does not exist (build it with `hps map`)")
        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("format") != FORMAT:
                    raise InputError(path, f"not an HPS localization database (format {f.attrs.get('format')!r})")
                if int(f.attrs["version"]) != VERSION:
                    raise InputError(
                        path,
                        f"database version {f.attrs['version']} (this HPS reads {VERSION}); rebuild it with `hps map`",
                    )
                names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["retrieval/names"][()]]
                images = []
                for name in names:
                    g = f["images"][name.replace("/", "|")]
                    images.append(
                        DbImage(
                            name,
                            g["keypoints"][()],
                            g["descriptors"][()],
                            g["points3d"][()],
                            json.loads(g.attrs["camera"]),
                            np.asarray(g.attrs["cam_to_world"]),
                            str(g.attrs["stamp"]),
                        )
                    )
                return cls(
                    str(f.attrs["mode"]),
                    str(f.attrs["frame"]),
                    json.loads(f.attrs["extractor"]),
                    images,
                    f["retrieval/codebook"][()],
                    f["retrieval/global"][()],
                    json.loads(f.attrs["meta"]),
                    json.loads(f.attrs.get("retrieval", '{"name": "vlad"}')),
                )
        except InputError:
            raise
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(path, f"damaged localization database ({exc}); rebuild it with `hps map`") from None
