"""Videos of a policy in nav_maze: the egocentric view beside a top-down map of the maze.

Each frame is ``size`` x ``2 * size`` pixels: on the left the agent's ``rgb`` observation scaled
up (nearest neighbour), on the right the maze seen from above (walls, goal and apples rendered by
MuJoCo) with the agent's trail, its position and its heading drawn on top with numpy.

The top-down camera is orthographic, centred on the maze and spans ``max(width, height)``
metres vertically (and horizontally: the frame is square); image row 0 is the +y edge.
:func:`world_to_pixel` is that mapping, checked against the rendered agent disc in the tests.

    from mjnav import suite, video
    env = suite.load("nav_maze", "static_goal_static_spawn_static_map")
    video.record_episode(env, lambda ts: 0, steps=300, out_path="run.mp4")
"""

from __future__ import annotations

import os
import tempfile
from typing import Callable, Union

import dm_env
import numpy as np

from mjnav.agents.base import Agent
from mjnav.checks import check_int, check_number
from mjnav.world.geometry import GEOMETRY
from mjnav.suite import nav_maze

FORMATS = (".mp4", ".gif")
MIN_SIZE, MAX_SIZE = 16, 2048
PROGRESS_MIN_STEPS = 200  # Runs this long show a tqdm bar (when stderr is a terminal).

# Colours drawn over the top-down view (RGB uint8).  The agent colour is its MuJoCo material.
AGENT_COLOR = (26, 77, 255)
TRAIL_COLOR = (255, 214, 0)
HEADING_COLOR = (255, 255, 255)
HEADING_LENGTH = 0.5  # Metres from the agent's centre along its yaw.

Policy = Union[Agent, Callable[[dm_env.TimeStep], int]]


# ---- checks ----
def check_out_path(out_path) -> str:
    """Returns the lower-case extension of ``out_path``; ValueError unless it is .mp4 or .gif."""
    ext = os.path.splitext(os.fspath(out_path))[1].lower()
    if ext not in FORMATS:
        raise ValueError(f"unsupported video extension {ext or '(none)'!r} in {os.fspath(out_path)!r}; "
                         f"allowed: {', '.join(FORMATS)}")
    return ext


# ---- geometry and drawing ----
def world_to_pixel(xy, extent: tuple[float, float], size: int) -> np.ndarray:
    """Maps world (x, y) in metres to continuous (col, row) pixel coordinates of the top-down view.

    ``extent`` is the maze's (width, height) in metres (:attr:`mjnav.world.maze.Maze.extent`); pixel
    (row, col) covers [col, col + 1) x [row, row + 1), so its index is ``floor`` of the result.
    Works on one point (2,) or many (n, 2).
    """
    xy = np.asarray(xy, dtype=np.float64)
    width, height = extent
    scale = size / max(width, height)  # Pixels per metre.
    col = (xy[..., 0] - width / 2) * scale + size / 2
    row = size / 2 - (xy[..., 1] - height / 2) * scale
    return np.stack([col, row], axis=-1)


def _resize_nearest(image: np.ndarray, size: int) -> np.ndarray:
    """Scales an (h, w, 3) image to (size, size, 3) by nearest neighbour."""
    h, w = image.shape[:2]
    if (h, w) == (size, size):
        return image
    rows = (np.arange(size) * h) // size
    cols = (np.arange(size) * w) // size
    return image[rows[:, None], cols[None, :]]


def _stamp(image: np.ndarray, points: np.ndarray, radius: float, color) -> None:
    """Paints every pixel whose centre lies within ``radius`` of a point (col, row), in place.

    The pixel containing each point is always painted, so thin lines stay unbroken.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not len(points):
        return
    r = int(np.ceil(radius))
    dc, dr = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
    base = np.floor(points).astype(np.int64)  # (n, 2) pixel containing each point.
    cols = base[:, 0, None] + dc.ravel()
    rows = base[:, 1, None] + dr.ravel()
    dist2 = (cols + 0.5 - points[:, 0, None]) ** 2 + (rows + 0.5 - points[:, 1, None]) ** 2
    keep = (dist2 <= radius ** 2) | ((dc.ravel() == 0) & (dr.ravel() == 0))
    h, w = image.shape[:2]
    keep &= (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    image[rows[keep], cols[keep]] = color


def _polyline_points(points: np.ndarray) -> np.ndarray:
    """Samples a polyline (n, 2) in pixel coordinates every half pixel, vertices included."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(points) < 2:
        return points
    seg = np.diff(points, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) * 2)).astype(np.int64)
    seg_index = np.repeat(np.arange(len(seg)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    samples = points[seg_index] + seg[seg_index] * t[:, None]
    return np.concatenate([samples, points[-1:]])


def draw_overlay(top_down: np.ndarray, position, yaw: float, extent: tuple[float, float],
                 trail=()) -> np.ndarray:
    """Returns a copy of a square top-down frame with the trail, agent disc and heading drawn.

    ``trail`` is an (n, 2) array of world positions, or a sequence of such polylines drawn
    without joining them (so a respawn teleport is not drawn as a line).
    """
    image = np.array(top_down, dtype=np.uint8, copy=True)
    size = image.shape[0]
    scale = size / max(extent)  # Pixels per metre.
    if isinstance(trail, np.ndarray):
        trail = [trail]
    line = max(0.5, size / 256)
    for polyline in trail:
        polyline = np.asarray(polyline, dtype=np.float64).reshape(-1, 2)
        _stamp(image, _polyline_points(world_to_pixel(polyline, extent, size)), line, TRAIL_COLOR)
    position = np.asarray(position, dtype=np.float64)
    centre = world_to_pixel(position, extent, size)
    _stamp(image, centre, max(1.0, GEOMETRY.agent_radius * scale), AGENT_COLOR)
    tip = position + HEADING_LENGTH * np.array([np.cos(yaw), np.sin(yaw)])
    heading = _polyline_points(world_to_pixel(np.stack([position, tip]), extent, size))
    # Start the heading at the rim of the disc so the agent's own pixel stays agent-coloured.
    rim = GEOMETRY.agent_radius * scale * 0.6
    heading = heading[np.hypot(*(heading - centre).T) >= rim]
    _stamp(image, heading, max(0.5, size / 200), HEADING_COLOR)
    return image


def compose_frame(ego_rgb: np.ndarray, top_down: np.ndarray, position, yaw: float,
                  extent: tuple[float, float], trail=(), size: int | None = None) -> np.ndarray:
    """One video frame, (size, 2 * size, 3) uint8: the egocentric view left, the map right.

    ``ego_rgb`` is the agent's (h, w, 3) observation; ``top_down`` a square top-down render of
    the maze (any size: both views are scaled to ``size`` by nearest neighbour, default the
    top-down's size).  ``position`` (x, y) metres, ``yaw`` radians counter-clockwise from +x and
    ``trail`` (see :func:`draw_overlay`) are drawn on the map; ``extent`` is the maze's
    (width, height) in metres.
    """
    ego_rgb = np.asarray(ego_rgb)
    top_down = np.asarray(top_down)
    for name, img in (("ego_rgb", ego_rgb), ("top_down", top_down)):
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"{name} must be an (h, w, 3) image, got shape {img.shape}")
    if top_down.shape[0] != top_down.shape[1]:
        raise ValueError(f"top_down must be square, got shape {top_down.shape}")
    size = top_down.shape[0] if size is None else check_int("size", size, 1, MAX_SIZE)
    left = _resize_nearest(ego_rgb.astype(np.uint8, copy=False), size)
    right = draw_overlay(_resize_nearest(top_down.astype(np.uint8, copy=False), size),
                         position, yaw, extent, trail)
    return np.concatenate([left, right], axis=1)


# ---- writing ----
def _open_writer(path: str, ext: str, fps: float):
    import imageio

    if ext == ".gif":
        # Pillow merges identical consecutive frames into one (their durations add up).
        return imageio.get_writer(path, format="GIF", mode="I", duration=1000.0 / fps, loop=0)
    return imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                              pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error")


def _file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


class _AtomicVideo:
    """Writes frames to a temporary file beside ``out_path`` and moves it there on success."""

    def __init__(self, out_path: str, ext: str, fps: float):
        directory = os.path.dirname(os.path.abspath(out_path))
        try:
            os.makedirs(directory, exist_ok=True)
            fd, self._tmp = tempfile.mkstemp(prefix=f".{os.path.basename(out_path)}.", suffix=ext,
                                             dir=directory)
        except OSError as exc:  # Name the video asked for, not the temporary file beside it.
            raise OSError(f"cannot write the video {out_path}: {exc.strerror or exc} "
                          f"(in {directory})") from None
        os.close(fd)
        self._out = out_path
        try:
            self._writer = _open_writer(self._tmp, ext, fps)
        except BaseException:
            os.unlink(self._tmp)
            raise

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)

    def commit(self) -> None:
        self._writer.close()
        os.chmod(self._tmp, _file_mode())
        os.replace(self._tmp, self._out)

    def abort(self) -> None:
        try:
            self._writer.close()
        except Exception:  # The writer may be what failed; the file is discarded anyway.
            pass
        if os.path.exists(self._tmp):
            os.unlink(self._tmp)


# ---- recording ----
def _top_down(env, size: int) -> np.ndarray:
    """The top-down render at ``size``, rendered smaller and scaled up past the largest render."""
    render_size = min(size, nav_maze.MAX_IMAGE_SIZE)
    return _resize_nearest(env.task.render_top_down(env.physics, render_size), size)


def record_episode(env: dm_env.Environment, policy: Policy, steps: int, out_path,
                   size: int = 256, fps: float = 12, progress: bool | None = None) -> dict:
    """Runs ``policy`` in nav_maze ``env`` for ``steps`` steps and writes the video ``out_path``.

    ``policy`` is an :class:`~mjnav.agents.base.Agent` (``reset()`` is called at each episode
    start) or a plain callable ``timestep -> action``.  The env is reset first and again at each
    episode end.  One frame per observed timestep: each episode's first and one per step, so
    ``frames = steps + episodes``.  The trail shows the positions since the episode start or the
    last respawn; it restarts at a respawn, so the teleport is never drawn.

    The format follows the extension: ``.mp4`` (H.264 through imageio-ffmpeg; ``size`` must be
    even) or ``.gif`` (Pillow, which merges identical consecutive frames, adding their
    durations).  The file is written to a temporary file in the same directory and moved into
    place at the end, so ``out_path`` never holds a partial video.  ``progress`` shows a tqdm bar
    (default: for runs of at least 200 steps, when stderr is a terminal).

    Returns ``{"path", "steps", "episodes", "frames", "total_reward", "goals", "apples"}``.
    """
    ext = check_out_path(out_path)
    out_path = os.fspath(out_path)
    steps = check_int("steps", steps, 1, 10**7)
    size = check_int("size", size, MIN_SIZE, MAX_SIZE)
    if ext == ".mp4" and size % 2:
        raise ValueError(f"size={size} is odd; H.264 (.mp4) needs an even frame height")
    fps = check_number("fps", fps, 0.0, 120.0, low_open=True)
    act = policy.act if hasattr(policy, "act") else policy
    if not callable(act):
        raise ValueError(f"policy must be an Agent (reset/act) or a callable, got {policy!r}")
    reset = getattr(policy, "reset", None) if hasattr(policy, "act") else None

    from tqdm import tqdm

    if progress is None:  # tqdm's disable=None: shown only when stderr is a terminal.
        disable = None if steps >= PROGRESS_MIN_STEPS else True
    else:
        disable = not progress
    bar = tqdm(total=steps, unit="step", desc=os.path.basename(out_path), leave=False,
               disable=disable)
    summary = {"path": out_path, "steps": 0, "episodes": 0, "frames": 0,
               "total_reward": 0.0, "goals": 0, "apples": 0}
    video = _AtomicVideo(out_path, ext, fps)
    trail: list[np.ndarray] = []

    def write(timestep: dm_env.TimeStep) -> None:
        obs = timestep.observation
        position = np.asarray(obs["position"], dtype=np.float64)
        trail.append(position)
        frame = compose_frame(obs["rgb"], _top_down(env, size), position, float(obs["yaw"]),
                              env.task.maze.extent, np.array(trail), size)
        video.append(frame)
        summary["frames"] += 1

    def start_episode() -> dm_env.TimeStep:
        timestep = env.reset()
        if reset is not None:
            reset()
        summary["episodes"] += 1
        trail.clear()
        write(timestep)
        return timestep

    try:
        timestep = start_episode()
        for step in range(steps):
            if timestep.last():
                timestep = start_episode()
            timestep = env.step(act(timestep))
            events = env.task.last_events
            summary["steps"] += 1
            summary["total_reward"] += float(timestep.reward or 0.0)
            summary["goals"] += int(events.goal)
            summary["apples"] += int(events.apples)
            if events.respawn_position is not None:
                trail.clear()
            write(timestep)
            bar.update(1)
            if step % 20 == 0:
                bar.set_postfix(reward=f"{summary['total_reward']:.1f}", goals=summary["goals"],
                                refresh=False)
    except BaseException:
        video.abort()
        raise
    finally:
        bar.close()
    video.commit()
    summary["total_reward"] = round(summary["total_reward"], 6)
    return summary
