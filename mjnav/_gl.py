"""Chooses MuJoCo's OpenGL backend before MuJoCo is imported.

With ``MUJOCO_GL`` unset MuJoCo tries GLFW, which dies on a machine without a display, so mjnav
picks EGL (Mesa's llvmpipe in software, or a GPU driver) unless the user already chose.  Mesa's
render threads are turned off by default (``LP_NUM_THREADS=0``): for small images on few cores
that is faster, and it avoids hangs in processes forked after a GL context exists.

MuJoCo and dm_control read ``MUJOCO_GL`` themselves when they are imported and fail with a
traceback on a value they do not know (``GLFW``, ``' egl'``), so a value that only differs in
case or spaces is written back normalised, and the modules that import them call
:func:`require_backend` first, which names a bad value in a :class:`RenderError`.
"""

from __future__ import annotations

import os

GL_BACKENDS = ("egl", "osmesa", "glfw")
# What to install (Debian package names) when a backend's libraries are missing.
INSTALL_HINTS = {"egl": "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri",
                 "osmesa": "apt-get install libosmesa6", "glfw": "pip install glfw, and a display"}


class RenderError(RuntimeError):
    """Rendering could not start on this machine."""


def choose_backend() -> str:
    """Sets MUJOCO_GL (default ``egl``, normalised) and friends unless already set; returns it.

    A value that is not a backend is left as it is (so that importing mjnav itself never fails);
    :func:`require_backend` reports it.
    """
    backend = os.environ.setdefault("MUJOCO_GL", "egl").strip().lower()
    if backend in GL_BACKENDS:
        os.environ["MUJOCO_GL"] = backend
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    os.environ.setdefault("LP_NUM_THREADS", "0")
    return backend


def require_backend() -> str:
    """The backend MUJOCO_GL names; RenderError naming the value when mjnav cannot render with it."""
    raw = os.environ.get("MUJOCO_GL", "")
    backend = raw.strip().lower()
    if backend not in GL_BACKENDS:
        raise RenderError(f"MUJOCO_GL={raw!r} is not a rendering backend mjnav can use; set it to "
                          f"one of {', '.join(GL_BACKENDS)} (or leave it unset for egl)")
    if backend == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RenderError("MUJOCO_GL=glfw needs a display but DISPLAY is unset; "
                          "use MUJOCO_GL=egl (or osmesa) for headless rendering")
    return backend


def backend_failed(exc: BaseException) -> RenderError:
    """The RenderError to raise when OpenGL could not start under the chosen backend."""
    backend = os.environ.get("MUJOCO_GL", "egl")
    hint = INSTALL_HINTS.get(backend)
    return RenderError(f"OpenGL could not start with MUJOCO_GL={backend!r}: {exc}"
                       + (f" ({hint}; or choose another backend with MUJOCO_GL)" if hint else ""))
