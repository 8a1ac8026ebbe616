"""The capture folder: find the inputs, name the outputs, write atomically, and
decide when a stage is up to date.

Layout (the README's "Capture folder" section)::

    CAPTURE/
      capture.toml      what is where, fps, subject, body model, config overrides
      scene/scan.ply    dense coloured point cloud (scene frame, Z up, metres)
      scene/mesh.*      optional mesh of the same scene
      scene/database/   posed photos (cameras.json + poses.json) or a COLMAP model
      sensors/          IMU recording, head-camera video, calibration photos
      gt/               ground truth, where known
      work/             every derived file, one per stage

A stage's output is up to date when it exists, is newer than every input file,
and was written under the same config digest. The digest is kept next to the
output as ``work/.<output name>.stamp.json``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from hps_core.atomic import write_atomic
from hps_core.config import Config, load_config
from hps_core.errors import InputError
from hps_core.outputs import STAGE_OUTPUTS

# Conventional locations of each input, tried in order when capture.toml is silent.
INPUT_PATTERNS: dict[str, tuple[str, ...]] = {
    "scan": ("scene/scan.ply",),
    "mesh": ("scene/mesh.glb", "scene/mesh.ply", "scene/mesh.obj"),
    "database": ("scene/database",),
    "imu": ("sensors/*.mvnx", "sensors/*.bvh", "sensors/*_pose.txt"),
    "headcam": ("sensors/*.mp4", "sensors/*.mov", "sensors/*.mkv", "sensors/*.avi"),
    "calibration": ("sensors/calibration",),
}


def _newest_mtime(paths: Iterable[Path]) -> float:
    newest = 0.0
    for p in paths:
        p = Path(p)
        if p.is_dir():
            for sub in p.rglob("*"):
                if sub.is_file():
                    newest = max(newest, sub.stat().st_mtime)
        elif p.exists():
            newest = max(newest, p.stat().st_mtime)
        else:
            return float("inf")  # a missing input can never be older than an output
    return newest


@dataclass
class Capture:
    root: Path
    config: Config

    @classmethod
    def open(cls, root: str | os.PathLike, overrides: Iterable[str] = ()) -> Capture:
        root = Path(root)
        if not root.is_dir():
            raise InputError(root, "capture folder does not exist")
        return cls(root=root, config=load_config(root / "capture.toml", overrides))

    @property
    def work(self) -> Path:
        return self.root / "work"

    def find_input(self, name: str) -> Path | None:
        """The path of input ``name``, or None when it is absent."""
        if name not in INPUT_PATTERNS:
            raise KeyError(name)
        configured = getattr(self.config.inputs, name)
        if configured:
            path = self.root / configured
            return path if path.exists() else None
        for pattern in INPUT_PATTERNS[name]:
            matches = sorted(self.root.glob(pattern))
            if matches:
                return matches[0]
        return None

    def input(self, name: str) -> Path:
        """The path of input ``name``; an input error naming what was looked for when absent."""
        path = self.find_input(name)
        if path is None:
            configured = getattr(self.config.inputs, name)
            looked = configured or " or ".join(INPUT_PATTERNS[name])
            raise InputError(
                self.root / (configured or INPUT_PATTERNS[name][0]), f"missing {name} input (looked for {looked})"
            )
        return path

    def output(self, stage: str) -> Path:
        return self.work / STAGE_OUTPUTS[stage]

    @staticmethod
    def _stamp(output: Path) -> Path:
        return output.with_name(f".{output.name}.stamp.json")

    def is_up_to_date(self, output: Path, inputs: Iterable[Path], digest: str) -> bool:
        output = Path(output)
        stamp = self._stamp(output)
        if not output.exists() or not stamp.exists():
            return False
        try:
            recorded = json.loads(stamp.read_text())["config"]
        except (ValueError, KeyError):
            return False
        return recorded == digest and output.stat().st_mtime >= _newest_mtime(inputs)

    def mark_done(self, output: Path, digest: str) -> None:
        write_atomic(self._stamp(Path(output)), json.dumps({"config": digest}))
