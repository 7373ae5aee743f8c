"""Headless OpenGL for MuJoCo, whatever was imported first.

``mujoco`` picks its GL backend once, when it is first imported, from ``MUJOCO_GL``; with the variable unset it
picks GLFW, which needs a display. ``torchrl_d2r`` sets ``MUJOCO_GL=egl`` when it is imported, but a script that
imports ``torchrl.envs``, ``mujoco``, ``metaworld`` or ``robosuite`` first (isort's order) has already bound GLFW.
:func:`ensure_headless_gl` repairs that before the first context is made: with no display and no ``MUJOCO_GL``
chosen by the user, it switches mujoco's context class to EGL (``mujoco.Renderer`` looks the class up at each
construction). Where it cannot (PyOpenGL already loaded for another platform, or ``MUJOCO_GL=glfw`` asked for
without a display), it raises an error that names the fix.
"""
from __future__ import annotations

import os
import sys

__all__ = ["ensure_headless_gl"]


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def ensure_headless_gl() -> str:
    """Makes sure ``mujoco.Renderer`` can open a context on this machine; returns the backend it will use.

    Raises:
        RuntimeError: no context can work (see the module docstring); the message says what to set.

    Examples:
        >>> ensure_headless_gl() in ("egl", "osmesa", "glfw", "glx")
        True
    """
    import mujoco.gl_context as gl_context

    chosen = gl_context._MUJOCO_GL  # MUJOCO_GL as mujoco read it at its import
    if chosen in ("egl", "osmesa", "glx"):
        return chosen
    if _has_display():
        return "glfw"
    fix = ("set MUJOCO_GL=egl (and PYOPENGL_PLATFORM=egl) in the shell, or import torchrl_d2r before torchrl, "
           "mujoco, metaworld and robosuite")
    if chosen not in ("",):  # the user asked for GLFW (or 'on'/'1') explicitly
        raise RuntimeError(f"MUJOCO_GL={os.environ.get('MUJOCO_GL', chosen)!r} needs a display, and this process "
                           f"has none (DISPLAY and WAYLAND_DISPLAY are unset): {fix}.")
    platform = os.environ.get("PYOPENGL_PLATFORM", "")
    if "OpenGL" in sys.modules and platform.lower() != "egl":
        raise RuntimeError("mujoco was imported before torchrl_d2r set MUJOCO_GL=egl, and PyOpenGL is already "
                           f"loaded for {platform or 'its default platform'!r}, so headless EGL cannot be "
                           f"switched on in this process: {fix}.")
    os.environ["PYOPENGL_PLATFORM"] = "egl"
    from mujoco.egl import GLContext

    gl_context.GLContext = GLContext
    gl_context._MUJOCO_GL = "egl"
    os.environ["MUJOCO_GL"] = "egl"  # for subprocesses (ParallelEnv workers, robosuite's own imports)
    return "egl"
