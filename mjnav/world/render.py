"""Offscreen rendering with one persistent GL context: RGB and depth from one render pass.

dm_control's ``physics.render()`` builds a new camera and scene on every call, and a new GL
context costs ~130 ms in software GL.  A :class:`Renderer` keeps one context, one scene and one
camera for its lifetime, reads colour and depth from the same pass, and can switch to a new
model by rebuilding only the ``MjrContext`` (~5 ms).
"""

from __future__ import annotations

import atexit
import importlib
import weakref

from mjnav._gl import backend_failed, require_backend

require_backend()  # MuJoCo reads MUJOCO_GL when imported; a bad value is named here first.

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

# Geom group of the agent's own body: drawn in the top-down view, hidden from its own eyes.
AGENT_GROUP = 3
# Geom group of the sky ceiling: seen from the agent's eyes, hidden from the top-down view.
SKY_GROUP = 4
# Geom group never drawn: wall boxes of open cells and unused apples, sunk under the floor.
HIDDEN_GROUP = 5


# Scene slots beyond one per model geom: for drawn sites (nav_maze draws one, the agent's) and
# the decorations MuJoCo adds when their visual flags are on (contact points, frames, ...).
DECOR_GEOMS = 100

_LIVE: "weakref.WeakSet[Renderer]" = weakref.WeakSet()


def _close_live_renderers() -> None:
    # Registered after MuJoCo's GL module, so it runs first at exit (atexit is last-in
    # first-out), while EGL can still free the contexts cleanly.
    for renderer in list(_LIVE):
        renderer.close()


def _gl_context(width: int, height: int):
    backend = require_backend()
    try:
        # Import the backend's module directly: mujoco.GLContext was bound to whatever MUJOCO_GL
        # said when mujoco was first imported, which may predate mjnav's choice.
        module = importlib.import_module(f"mujoco.{backend}")
        context = module.GLContext(width, height)
    except Exception as exc:  # The GL libraries raise many types; name the backend instead.
        raise backend_failed(exc) from exc
    atexit.unregister(_close_live_renderers)
    atexit.register(_close_live_renderers)
    return context


class _NotCopyable:
    """Refuses copy.deepcopy and pickling, which would duplicate a live OpenGL context."""

    def __reduce_ex__(self, protocol):
        raise TypeError(
            f"a {type(self).__name__} owns an OpenGL context and cannot be copied or pickled, nor "
            "can the mjnav environment that holds it; build another with mjnav.suite.load() and "
            "the same task_kwargs (the same random seed gives the same episodes)")


class SharedContext(_NotCopyable):
    """One OpenGL context that several :class:`Renderer` objects draw with, in one thread.

    Environments stepped together by one process (a training worker's batch) share one context
    instead of making one each: a context costs ~130 ms to create and its own driver state, and
    16 contexts in one process stepped 10-25% slower than one (``MEASURED.md``).  Each renderer
    keeps its own ``MjrContext`` (its model's textures and offscreen buffers) inside the shared
    context.  The context is freed when the last renderer using it closes.
    """

    def __init__(self):
        """Creates the GL context."""
        self.gl = _gl_context(64, 64)
        self.bound: object = None  # The MjrContext whose offscreen buffer is bound.
        self._users = 0

    def make_current(self) -> None:
        """Makes the context current in this thread."""
        self.gl.make_current()

    def _acquire(self) -> None:
        self._users += 1

    def _release(self) -> None:
        self._users -= 1
        if self._users <= 0 and self.gl is not None:
            self.gl.free()
            self.gl = None


class Renderer(_NotCopyable):
    """Renders cameras of one MuJoCo model into uint8 RGB and metric float32 depth images.

    Each image size gets its own offscreen buffer of exactly that size (made on first use):
    every render clears its whole buffer, so an 84x84 view drawn into a 256x256 buffer (kept
    for videos) would pay for clearing nine times the pixels.  ``context`` shares one GL context
    between renderers used by the same thread (see :class:`SharedContext`); by default each
    renderer has its own.
    """

    def __init__(self, model: mujoco.MjModel, context: SharedContext | None = None):
        """Joins ``context`` (or creates a GL context); offscreen buffers come per image size on first render."""
        self._ctx = context if context is not None else SharedContext()
        self._ctx._acquire()
        self._ctx.make_current()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._option = mujoco.MjvOption()
        self._option.geomgroup[HIDDEN_GROUP] = False
        self._buffers: dict[tuple[int, int], mujoco.MjrContext] = {}
        self.set_model(model)
        _LIVE.add(self)

    def set_model(self, model: mujoco.MjModel) -> None:
        """Points the renderer at a (new) model, keeping the GL context.

        The scene has a slot for every geom of the model (plus :data:`DECOR_GEOMS`): a full
        scene drops the geoms past its ``maxgeom`` with only a logged warning, walls of large mazes
        included.
        """
        self._free_buffers()
        self._model = model
        self._scene = mujoco.MjvScene(model, maxgeom=model.ngeom + DECOR_GEOMS)
        self._near = model.vis.map.znear * model.stat.extent
        self._far = model.vis.map.zfar * model.stat.extent

    def _buffer(self, width: int, height: int) -> mujoco.MjrContext:
        """The MjrContext whose offscreen buffer is ``width`` x ``height``, bound for drawing."""
        key = (width, height)
        if key not in self._buffers:
            vis = self._model.vis.global_
            saved = vis.offwidth, vis.offheight
            vis.offwidth, vis.offheight = key  # MjrContext sizes its buffer from the model.
            try:
                con = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_100)
            finally:
                vis.offwidth, vis.offheight = saved
            con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
            self._buffers[key] = con
            self._ctx.bound = None
        con = self._buffers[key]
        if self._ctx.bound is not con:  # Another size, or another renderer of a shared context.
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
            self._ctx.bound = con
        return con

    def render(self, data: mujoco.MjData, camera_id: int, width: int, height: int,
               depth: bool = True, show_agent: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Renders ``camera_id``; returns ``(rgb (H, W, 3) uint8, depth (H, W) float32 metres | None)``.

        ``show_agent`` draws the agent's own body and leaves out the sky, for views from above;
        by default the view is the agent's own (its body hidden, the sky drawn).
        """
        self._ctx.make_current()
        con = self._buffer(width, height)
        self._camera.fixedcamid = camera_id
        self._option.geomgroup[AGENT_GROUP] = show_agent
        self._option.geomgroup[SKY_GROUP] = not show_agent
        mujoco.mjv_updateScene(self._model, data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        rect = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(rect, self._scene, con)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        raw_depth = np.empty((height, width), dtype=np.float32) if depth else None
        mujoco.mjr_readPixels(rgb, raw_depth, rect, con)
        rgb = rgb[::-1].copy()
        if raw_depth is None:
            return rgb, None
        # Reverse-Z depth buffer (0 = far plane) to metric distance along the optical axis.
        n, f = self._near, self._far
        metric = (n * f) / (n + raw_depth[::-1] * (f - n))
        return rgb, metric.astype(np.float32)

    def _free_buffers(self) -> None:
        if self._buffers:
            self._ctx.make_current()
            for con in self._buffers.values():
                con.free()
            self._buffers.clear()
        self._ctx.bound = None

    def close(self) -> None:
        """Frees this renderer's GL resources (and the context, if no other renderer shares it)."""
        if self._ctx is not None:
            self._free_buffers()
            self._ctx._release()
            self._ctx = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # Interpreter shutdown may have torn down GL already.
            pass
