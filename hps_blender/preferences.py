"""Add-on preferences, and where the ``hps`` engine is.

The extension bundles ``hps_core`` (a wheel of this project) and the light wheels it needs,
so that everything Blender does in its own process (scene import, the body, contact sets,
result playback) works in a Blender whose Python has only numpy. The heavy work (fit,
render) runs in the **engine**: the ``.venv`` that ``make install`` creates, started as a
subprocess. It is found, in this order:

1. the preference "hps executable", when it is set;
2. this Python itself, when it has the engine's packages (the ``bpy`` module inside the
   ``.venv``);
3. an ``hps`` command on ``PATH``;
4. ``.venv/bin/hps`` of the checkout that the extension zip was built from
   (``build_info.json``, written by ``make extension``).

When none is found, the buttons that need it are greyed out, and their tooltip says how to
install it (:data:`INSTALL_HINT`).
"""

from __future__ import annotations

import time

import bpy

from .properties import addon_package

INSTALL_HINT = (
    "install the HPS engine: in a clone of the HPS repository run `make install`, then set "
    "Preferences > Add-ons > HPS > 'hps executable' to its .venv/bin/hps (or put that hps on PATH)"
)
_ENGINE_MODULES = ("torch", "pycolmap", "cv2")
_CACHE_S = 2.0  # panels redraw often; the file system is asked at most this often
_cache: dict = {"key": None, "at": 0.0, "value": None}


class EngineMissing(RuntimeError):
    pass


def preferences():
    addon = bpy.context.preferences.addons.get(addon_package())
    return addon.preferences if addon else None


def _build_info() -> dict:
    import json
    from pathlib import Path

    path = Path(__file__).with_name("build_info.json")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _find_engine(preference: str) -> list[str]:
    import importlib.util
    import os
    import shutil
    import sys
    from pathlib import Path

    if preference:
        path = Path(bpy.path.abspath(preference))
        if not path.is_file() or not os.access(path, os.X_OK):
            raise EngineMissing(f"the 'hps executable' preference, {path}, is not an executable file; {INSTALL_HINT}")
        return [str(path)]
    if all(importlib.util.find_spec(m) is not None for m in _ENGINE_MODULES):
        return [sys.executable, "-m", "hps_core.cli"]
    found = shutil.which("hps")
    if found:
        return [found]
    checkout = _build_info().get("checkout")
    if checkout:
        for candidate in (Path(checkout) / ".venv" / "bin" / "hps", Path(checkout) / ".venv" / "Scripts" / "hps.exe"):
            if candidate.is_file() and os.access(candidate, os.X_OK):
                return [str(candidate)]
    raise EngineMissing(f"no hps engine found: {INSTALL_HINT}")


def hps_command() -> list[str]:
    """The command line that runs the ``hps`` CLI of the engine (module doc);
    :class:`EngineMissing` saying how to install it when there is none."""
    prefs = preferences()
    preference = prefs.hps_executable.strip() if prefs else ""
    now = time.monotonic()
    if _cache["key"] == preference and now - _cache["at"] < _CACHE_S:
        value = _cache["value"]
    else:
        try:
            value = _find_engine(preference)
        except EngineMissing as exc:
            value = exc
        _cache.update(key=preference, at=now, value=value)
    if isinstance(value, EngineMissing):
        raise value
    return list(value)


def engine_poll(operator_class) -> bool:
    """``poll`` of the operators that need the engine: False, with the reason as the
    greyed-out button's tooltip, when there is none."""
    try:
        hps_command()
        return True
    except EngineMissing as exc:
        operator_class.poll_message_set(str(exc))
        return False


def _forget_engine(self, context) -> None:
    _cache["key"] = None


class HPS_AP_preferences(bpy.types.AddonPreferences):
    # Blender matches add-on preferences by the package name (bl_ext.<repo>.hps once installed).
    bl_idname = addon_package()

    hps_executable: bpy.props.StringProperty(
        name="hps executable",
        subtype="FILE_PATH",
        update=_forget_engine,
        description="the engine's hps command (.venv/bin/hps of `make install`), which runs fits and renders "
        "in the background (empty: found automatically)",
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "hps_executable")
        try:
            layout.label(text="engine: " + " ".join(hps_command()), icon="CHECKMARK")
        except EngineMissing as exc:
            layout.label(text=str(exc), icon="ERROR")


CLASSES = (HPS_AP_preferences,)
