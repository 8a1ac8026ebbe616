"""Add-on preferences, and the one place that makes ``hps_core`` importable.

With the ``bpy`` module in the HPS ``.venv``, ``hps_core`` is importable as it is. Inside a
Blender binary, whose bundled Python (3.11 in Blender 4.2-5.0) has no torch or pycolmap,
the preferences point at the site-packages of the HPS ``.venv``.
"""
from __future__ import annotations

import sys

import bpy

from .properties import addon_package


class CoreMissing(RuntimeError):
    pass


def preferences():
    addon = bpy.context.preferences.addons.get(addon_package())
    return addon.preferences if addon else None


def ensure_core() -> None:
    """Import ``hps_core``, first adding the preference's site-packages to ``sys.path``;
    :class:`CoreMissing` with what to set when that fails."""
    try:
        import hps_core  # noqa: F401
        return
    except ImportError:
        pass
    prefs = preferences()
    site = bpy.path.abspath(prefs.core_site_packages) if prefs and prefs.core_site_packages else ""
    if site and site not in sys.path:
        sys.path.append(site)
    try:
        import hps_core  # noqa: F401
    except ImportError as exc:
        raise CoreMissing(
            "HPS core not found: set Preferences > Add-ons > HPS > 'HPS site-packages' to the "
            f"site-packages folder of the HPS .venv ({exc})") from None


def hps_command() -> list[str]:
    """The command line that runs the ``hps`` CLI: the preference; else the ``hps`` beside
    the preference's site-packages (``.venv/bin/hps``); else this Python's ``-m
    hps_core.cli`` when it has the core itself (the bpy module in the .venv); else ``hps``
    on PATH."""
    import shutil
    from pathlib import Path

    prefs = preferences()
    if prefs and prefs.hps_executable:
        return [bpy.path.abspath(prefs.hps_executable)]
    site = bpy.path.abspath(prefs.core_site_packages) if prefs and prefs.core_site_packages else ""
    parents = Path(site).resolve().parents if site else ()
    if len(parents) >= 3:
        venv = parents[2]  # .venv/lib/python3.11/site-packages
        for candidate in (venv / "bin" / "hps", venv / "Scripts" / "hps.exe"):
            if candidate.exists():
                return [str(candidate)]
    if site not in sys.path or not site:
        try:
            import hps_core  # noqa: F401  (importable without the preference: this Python has it)
            return [sys.executable, "-m", "hps_core.cli"]
        except ImportError:
            pass
    found = shutil.which("hps")
    if found:
        return [found]
    raise CoreMissing("no `hps` command: set Preferences > Add-ons > HPS > 'hps executable' "
                      "to .venv/bin/hps of your HPS install")


class HPS_AP_preferences(bpy.types.AddonPreferences):
    # Blender matches add-on preferences by the package name (bl_ext.<repo>.hps once installed).
    bl_idname = addon_package()

    core_site_packages: bpy.props.StringProperty(
        name="HPS site-packages", subtype="DIR_PATH",
        description="site-packages of the HPS .venv (needed inside a Blender binary, whose Python "
                    "lacks torch and pycolmap)")
    hps_executable: bpy.props.StringProperty(
        name="hps executable", subtype="FILE_PATH",
        description="the hps command that runs fits in the background (default: found automatically)")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "core_site_packages")
        layout.prop(self, "hps_executable")


CLASSES = (HPS_AP_preferences,)
