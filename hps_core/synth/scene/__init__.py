"""Procedural indoor scenes for synthetic captures: rooms joined by doorways, textured
walls, floors and ceilings, chairs and benches, a staircase up to a landing, and the
dense coloured "scan" sampled from it.

Everything is in the scene frame: Z up, metres, the floor of every room at z = 0. The
same seed gives the same scene, byte for byte; another seed gives another layout.

- :mod:`~hps_core.synth.scene.params`: the presets (``SceneParams``) and shared limits;
- :mod:`~hps_core.synth.scene.layout`: the records of a layout (``SceneLayout``, rooms,
  seats, stairs, the walkable grid) and ``gt/scene.json``;
- :mod:`~hps_core.synth.scene.placement`: drawing a random layout;
- :mod:`~hps_core.synth.scene.textures`: the procedural textures and their atlas;
- :mod:`~hps_core.synth.scene.mesh`: the textured triangle mesh;
- :mod:`~hps_core.synth.scene.scan`: the scanner's point cloud and its PLY;
- :mod:`~hps_core.synth.scene.build`: all of it from a seed, and the files of a capture.
"""

from hps_core.synth.scene.build import write_scene
from hps_core.synth.scene.layout import SceneLayout

__all__ = ["SceneLayout", "write_scene"]
