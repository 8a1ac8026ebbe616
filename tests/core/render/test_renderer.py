"""The one seam to Blender: the core finds its renderer by name through the
``hps.renderers`` entry points, and draws only through it."""

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
from helpers import ROOT

from hps_core.errors import InputError
from hps_core.geometry.camera import Camera, look_at
from hps_core.render import renderer as seam
from hps_core.synth.queries import write_queries


class FlatRenderer:
    """A renderer that paints every view one grey and records what it was asked."""

    def __init__(self):
        self.calls = []

    def pinhole_views(self, scene_file, cam_to_world, width, height, focal_px, log_path=None, **options):
        self.calls.append((scene_file, np.asarray(cam_to_world).shape, width, height, focal_px, log_path))
        for _ in cam_to_world:
            yield np.full((height, width, 3), 128, np.uint8)

    def capture_video(self, *args, **kwargs):
        raise AssertionError("not used here")


def test_the_blender_renderer_is_registered_and_loads_without_bpy():
    assert "blender" in seam.available_renderers()
    found = seam.find_renderer("blender")
    assert type(found).__name__ == "BlenderRenderer"
    assert callable(found.pinhole_views) and callable(found.capture_video)


def test_an_unknown_renderer_is_an_input_error_that_says_how_to_install_one(monkeypatch):
    with pytest.raises(InputError, match="no renderer 'povray' is installed.*make install"):
        seam.find_renderer("povray")
    monkeypatch.setenv("HPS_RENDERER", "povray")
    with pytest.raises(InputError, match="povray"):
        seam.find_renderer()


def test_synthetic_views_are_drawn_by_the_renderer_they_are_handed(tmp_path):
    renderer = FlatRenderer()
    camera = Camera("PINHOLE", 64, 48, [50.0, 50.0, 31.5, 23.5])
    poses = np.stack([look_at([0.0, 0.0, 1.5], [1.0, 0.0, 1.5]), look_at([0.0, 0.0, 1.5], [0.0, 1.0, 1.5])])
    write_queries(tmp_path, tmp_path / "q", ["a", "b"], poses, camera, renderer=renderer)
    ((scene_file, shape, width, height, _, log_path),) = renderer.calls
    assert scene_file == tmp_path / "scene" / "mesh.glb" and shape == (2, 4, 4)
    assert log_path == tmp_path / "work" / "logs" / "synth_blender.log"
    image = cv2.imread(str(tmp_path / "q" / "images" / "a.png"))
    assert image.shape == (48, 64, 3) and abs(int(np.median(image)) - 128) <= 1
    assert set(json.loads((tmp_path / "q" / "query_poses.json").read_text())) == {"a", "b"}


def test_hps_render_without_its_renderer_exits_2_naming_it(tmp_path):
    env = {**os.environ, "HPS_RENDERER": "povray"}
    result = subprocess.run(
        [sys.executable, "-m", "hps_core.cli", "render", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )
    assert result.returncode == 2, result.stderr
    assert "no renderer 'povray' is installed" in result.stderr
    assert not list(tmp_path.iterdir())  # nothing written
