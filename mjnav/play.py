"""Drive the agent yourself: a window with the egocentric view beside the top-down map.

    mjnav play --task static_goal_static_spawn_static_map --map 127

    from mjnav import play, suite
    env = suite.load("nav_maze", "random_goal_random_spawn_static_map", {"map_id": 127})
    play.play(env)                                    # the keyboard, until Esc/Q
    play.play(env, keys=play.parse_script("w*10,r"))  # scripted keys, through the same loop

Keys (GLFW key tokens, named after their US-layout positions): W/Up forward, S/Down backward,
A/Left turn left, D/Right turn right; with the ``mirowski8`` action set also Z/X strafe left and
right, and W+A / W+D the combined forward-and-turn actions.  R starts a new episode, Esc or Q
quits, as does closing the window.  Keys map to action *names*, looked up in the env's
``task.action_names``, so a binding works with any action set that has the action.

One env step per frame while a movement key is held, at ``fps`` frames per second (default: real
time, one frame per control step: 12.5 at the default 0.08 s).  A key pressed and released
between two frames still gives its one step, so a tap is one step and holding walks.  This is
Memory Maze's GUI (``gui/run_gui.py`` in jurgisp/memory-maze: a step per frame at ``--fps 10``
from the keys held or pressed since the last frame) without its no-op action, which nav_maze
does not have: no key held, no step.  MiniWorld's ``manual_control.py`` steps once per key
press instead.  Held keys that name a combined action (``forward`` + ``turn_left`` is
``forward_turn_left``) give it, as Memory Maze maps Up+Left to forward-left; otherwise the key
pressed last wins.  After the episode's last step the next movement starts a new episode.  The
status bar under the views and the window title show the episode, its step count, reward,
goals and apples.

Scripted keys, for tests and demos: ``keys`` is an iterable of frames, each a collection of
GLFW key codes pressed in that frame (:func:`parse_script` makes one from text such as
``"w*10,a+w*3,none,r,w*2"``: comma-separated frames of ``+``-joined key names, ``*N`` repeating
a frame, ``none`` a frame without keys).  The loop reads them through the same one function
per frame that reads the keyboard, so the real window, rendering and env steps run; it ends
when the script does.  ``mjnav play`` takes them as the hidden option ``--script KEYS``.

OpenGL.  The env renders its observations offscreen as everywhere in mjnav (``MUJOCO_GL``,
default EGL, see :mod:`mjnav._gl`): the play window shows exactly what training and evaluation
see.  The window is a GLFW window, which this module opens itself, and it only shows the
composed RGB frame (:func:`mjnav.video.compose_frame`) with MuJoCo's own ``mjr_drawPixels``
and ``mjr_label`` on an ``MjrContext`` of its own, so PyOpenGL is not involved.  Both contexts
must come from the same window-system API: libglvnd lets a thread have a current context of
one API only (``src/EGL/libegl.c``: "Another window API already has a current context"), and
a GLX window context next to mjnav's EGL context failed under Xvfb with ``BadAccess`` in
``X_GLXMakeCurrent``.  So under EGL the window's context is made through EGL as well
(``GLFW_CONTEXT_CREATION_API = GLFW_EGL_CONTEXT_API``, an X11 window with an EGL context, as on
Wayland), and under ``MUJOCO_GL=glfw`` (whose offscreen contexts are hidden GLFW windows) it is
GLFW's native one; OSMesa renders without any window system and is refused.  Setting
``MUJOCO_GL=glfw`` before importing mjnav instead (re-executing ``mjnav play``) also works under
Xvfb, but changes the renderer that the env's observations come from and costs a second start.
"""

from __future__ import annotations

import os
import time
import warnings
from typing import Iterable, Iterator, NamedTuple, Sequence

import dm_env
import glfw
import mujoco
import numpy as np

from mjnav._gl import RenderError, require_backend
from mjnav.checks import check_int, check_number
from mjnav.suite import nav_maze
from mjnav.video import MAX_SIZE, MIN_SIZE, compose_frame

DEFAULT_SIZE = 320  # Pixels per view; the window is 2 * size wide.
MAX_FPS = 1000.0
MAX_REPEAT = 10**6  # Largest N of a script's ``KEY*N``.

# Key names of scripts (and of the help line): the letters, the arrows and Esc.
KEY_NAMES = {**{chr(c).lower(): getattr(glfw, f"KEY_{chr(c)}") for c in range(ord("A"), ord("Z") + 1)},
             "up": glfw.KEY_UP, "down": glfw.KEY_DOWN, "left": glfw.KEY_LEFT,
             "right": glfw.KEY_RIGHT, "esc": glfw.KEY_ESCAPE}
IDLE = "none"  # A script frame without keys.

# Movement keys -> action names of nav_maze.ACTION_SETS.
KEY_ACTIONS = {
    glfw.KEY_W: "forward", glfw.KEY_UP: "forward",
    glfw.KEY_S: "backward", glfw.KEY_DOWN: "backward",
    glfw.KEY_A: "turn_left", glfw.KEY_LEFT: "turn_left",
    glfw.KEY_D: "turn_right", glfw.KEY_RIGHT: "turn_right",
    glfw.KEY_Z: "strafe_left", glfw.KEY_X: "strafe_right",
}
RESET_KEYS = (glfw.KEY_R,)
QUIT_KEYS = (glfw.KEY_ESCAPE, glfw.KEY_Q)

BACKGROUND = (0.15, 0.15, 0.15)  # Window around the views, RGB in [0, 1].
STATUS_PAD = 8  # Pixels of status bar beyond one line of MuJoCo's normal font.


class KeyFrame(NamedTuple):
    """The keys of one frame: pressed since the last frame, and held (both in press order)."""

    pressed: tuple[int, ...]
    held: tuple[int, ...]


# ---- keys ----
def parse_script(text: str) -> list[tuple[int, ...]]:
    """Key frames from ``"w*10,a+w*3,none,r"``: the GLFW key codes pressed in each frame.

    Frames are comma-separated; a frame is key names (:data:`KEY_NAMES`) joined by ``+``, or
    ``none`` for a frame without keys, optionally followed by ``*N`` to repeat it N times.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"a key script must be frames like 'w*10,r', got {text!r}")
    frames: list[tuple[int, ...]] = []
    for token in text.split(","):
        keys, star, count = token.strip().partition("*")
        repeat = 1
        if star:
            if not count.strip().isdigit():
                raise ValueError(f"bad repeat count in key script frame {token.strip()!r}; "
                                 "write KEY*N with a whole number N, e.g. w*10")
            repeat = int(count)
            if not 1 <= repeat <= MAX_REPEAT:
                raise ValueError(f"repeat count {repeat} in key script frame {token.strip()!r} is "
                                 f"out of range; allowed 1..{MAX_REPEAT}")
        names = [n.strip().lower() for n in keys.split("+")]
        if names == [IDLE]:
            frame: tuple[int, ...] = ()
        else:
            unknown = [n for n in names if n not in KEY_NAMES]
            if unknown:
                raise ValueError(f"unknown key {unknown[0]!r} in key script frame {token.strip()!r}; "
                                 f"keys: {', '.join(KEY_NAMES)}, or {IDLE!r} for no key")
            frame = tuple(KEY_NAMES[n] for n in names)
        frames.extend([frame] * repeat)
    return frames


def action_for(held: Sequence[int], action_names: Sequence[str]) -> int | None:
    """The index in ``action_names`` that the held movement keys ask for; None if they ask none.

    Keys map to names through :data:`KEY_ACTIONS`; names the action set lacks are ignored.  Two
    held names ``a`` and ``b`` whose combination ``a_b`` is an action give it; otherwise the
    name of the key pressed last (``held`` is in press order) wins.
    """
    action_names = list(action_names)
    names = [KEY_ACTIONS[k] for k in held if k in KEY_ACTIONS]
    for first in names:
        for second in names:
            if f"{first}_{second}" in action_names:
                return action_names.index(f"{first}_{second}")
    for name in reversed(names):
        if name in action_names:
            return action_names.index(name)
    return None


def key_help(action_names: Sequence[str]) -> str:
    """One line naming the keys of ``action_names`` and of reset and quit."""
    label = {code: name.capitalize() for name, code in KEY_NAMES.items()}
    keys_of = {}
    for code, name in KEY_ACTIONS.items():
        keys_of.setdefault(name, []).append(label[code])
    parts = []
    for action in action_names:
        if action in keys_of:
            parts.append(f"{'/'.join(keys_of[action])} {action.replace('_', ' ')}")
            continue
        for first, first_keys in keys_of.items():
            second = action.removeprefix(f"{first}_")
            if second != action and second in keys_of:
                parts.append(f"{first_keys[0]}+{keys_of[second][0]} {action.replace('_', ' ')}")
    reset = "/".join(label[k] for k in RESET_KEYS)
    quit_ = "/".join(label[k] for k in QUIT_KEYS)
    return f"keys: {', '.join(parts)}; {reset} new episode, {quit_} quit"


class _Keyboard:
    """The GLFW window's key events, read as one :class:`KeyFrame` per frame."""

    def __init__(self, window):
        # Key -> the count of its last press, for the keys held and those tapped since the last read.
        self._order: dict[int, int] = {}
        self._down: set[int] = set()
        self._pressed: list[int] = []
        self._presses = 0
        glfw.set_key_callback(window, self._on_key)

    def _on_key(self, window, key: int, scancode: int, action: int, mods: int) -> None:
        if action == glfw.PRESS:  # Auto-repeat (glfw.REPEAT) adds nothing: held keys step anyway.
            self._presses += 1
            self._order[key] = self._presses
            self._down.add(key)
            self._pressed.append(key)
        elif action == glfw.RELEASE:
            self._down.discard(key)

    def read(self) -> KeyFrame:
        """The keys pressed since the last read, and those held now or tapped in between."""
        pressed = tuple(self._pressed)
        held = tuple(sorted(self._down | set(pressed), key=self._order.__getitem__))
        self._pressed.clear()
        self._order = {k: self._order[k] for k in self._down}
        return KeyFrame(pressed, held)


def _scripted(frames: Iterable[Iterable[int]]) -> Iterator[KeyFrame]:
    for keys in frames:
        keys = tuple(keys)
        yield KeyFrame(keys, keys)


# ---- the window ----
def check_window() -> int:
    """The GLFW context-creation API a play window uses here; RenderError when none can open.

    A window needs a display (DISPLAY or WAYLAND_DISPLAY) and a context of the same
    window-system API as mjnav's offscreen ones (see the module docstring): EGL's under the
    default ``MUJOCO_GL=egl``, GLFW's native one under ``MUJOCO_GL=glfw``; OSMesa has none.
    """
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RenderError("play needs a display to open its window, but DISPLAY is unset; "
                          "run it under a desktop or xvfb-run")
    backend = require_backend()
    if backend == "osmesa":
        raise RenderError("play cannot show a window with MUJOCO_GL='osmesa' (OSMesa renders "
                          "without a window system); unset MUJOCO_GL (EGL) or set MUJOCO_GL=glfw")
    return glfw.EGL_CONTEXT_API if backend == "egl" else glfw.NATIVE_CONTEXT_API


def _glfw_call(what: str, function, *args):
    """Calls a GLFW function; RenderError with GLFW's own message when it returns nothing."""
    with warnings.catch_warnings():  # pyGLFW also reports each error as a GLFWError warning.
        warnings.simplefilter("ignore", glfw.GLFWError)
        result = function(*args)
        code, detail = glfw.get_error()
    if not result:
        detail = detail.decode(errors="replace") if code else "no detail from GLFW"
        raise RenderError(f"{what} on DISPLAY={os.environ.get('DISPLAY')!r}: {detail}")
    return result


class _Window:
    """A GLFW window that shows a composed frame over a one-line status bar."""

    def __init__(self, size: int, title: str):
        api = check_window()
        _glfw_call("GLFW could not start", glfw.init)
        glfw.default_window_hints()  # mujoco.glfw leaves VISIBLE=0 set for its hidden windows.
        glfw.window_hint(glfw.CONTEXT_CREATION_API, api)
        glfw.window_hint(glfw.VISIBLE, glfw.FALSE)  # Shown once sized to the status bar.
        hint = (" (or try MUJOCO_GL=glfw, GLFW's native context)"
                if api == glfw.EGL_CONTEXT_API else "")
        self.handle = _glfw_call(f"GLFW could not open a window{hint}", glfw.create_window,
                                 2 * size, size, title, None, None)
        glfw.make_context_current(self.handle)
        glfw.swap_interval(0)  # The loop paces its frames itself.
        try:  # Fonts and the window buffer; the empty model has nothing else to upload.
            self._con = mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"),
                                          mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as exc:  # MuJoCo's FatalError, e.g. an OpenGL version too old.
            glfw.make_context_current(None)
            glfw.destroy_window(self.handle)
            raise RenderError(f"MuJoCo cannot draw in the play window's OpenGL context: {exc}") from exc
        self.bar = self._con.charHeight + STATUS_PAD
        self._title = title
        glfw.set_window_size(self.handle, 2 * size, size + self.bar)
        glfw.show_window(self.handle)

    def view_size(self) -> int:
        """The side of each view that fits the window's framebuffer now (0 when minimised)."""
        width, height = glfw.get_framebuffer_size(self.handle)
        side = min(height - self.bar, width // 2)
        return 0 if side < MIN_SIZE else min(side, MAX_SIZE)

    def show(self, frame: np.ndarray | None, status: str, title: str) -> None:
        """Draws ``frame`` (size, 2 * size, 3) at the top left and ``status`` under it."""
        glfw.make_context_current(self.handle)  # The env's renders made its own context current.
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_WINDOW, self._con)
        width, height = glfw.get_framebuffer_size(self.handle)
        mujoco.mjr_rectangle(mujoco.MjrRect(0, 0, width, height), *BACKGROUND, 1.0)
        bottom = height  # Of the frame: OpenGL's rows count from the bottom.
        if frame is not None:
            rows, cols = frame.shape[:2]
            bottom = height - rows
            mujoco.mjr_drawPixels(np.ascontiguousarray(frame[::-1]).ravel(), None,
                                  mujoco.MjrRect(0, bottom, cols, rows), self._con)
        mujoco.mjr_label(mujoco.MjrRect(0, max(0, bottom - self.bar), width, self.bar),
                         mujoco.mjtFont.mjFONT_NORMAL, status, *BACKGROUND, 1.0, 1.0, 1.0, 1.0,
                         self._con)
        glfw.swap_buffers(self.handle)
        if title != self._title:
            glfw.set_window_title(self.handle, title)
            self._title = title

    def wait_until(self, deadline: float) -> None:
        """Handles window events until ``deadline`` (time.monotonic seconds)."""
        glfw.poll_events()
        while (left := deadline - time.monotonic()) > 0:
            glfw.wait_events_timeout(left)

    def should_close(self) -> bool:
        """Whether the window's close button was pressed."""
        return bool(glfw.window_should_close(self.handle))

    def close(self) -> None:
        """Frees the window and its MjrContext; GLFW stays initialised for other windows."""
        if self.handle is not None:
            glfw.make_context_current(self.handle)
            self._con.free()
            glfw.make_context_current(None)
            glfw.destroy_window(self.handle)
            self.handle = None


# ---- the game ----
class _Game:
    """The env's episode as the player sees it: counts, the trail and the composed frame."""

    def __init__(self, env: dm_env.Environment):
        self.env = env
        self.summary = {"steps": 0, "episodes": 0, "total_reward": 0.0, "goals": 0, "apples": 0}
        self.new_episode()

    def new_episode(self) -> None:
        """Resets the env: a new episode with its own step count, reward, goals and apples."""
        self.timestep = self.env.reset()
        self.summary["episodes"] += 1
        self.episode = {"steps": 0, "reward": 0.0, "goals": 0, "apples": 0}
        self.trail = [self.position()]
        self._frame = None

    def step(self, action: int) -> None:
        """One env step (after a new episode if the last one has ended)."""
        if self.timestep.last():
            self.new_episode()
        self.timestep = self.env.step(action)
        events = self.env.task.last_events
        reward = float(self.timestep.reward or 0.0)
        for counts in (self.summary, self.episode):
            counts["steps"] += 1
            counts["goals"] += int(events.goal)
            counts["apples"] += int(events.apples)
        self.summary["total_reward"] += reward
        self.episode["reward"] += reward
        if events.respawn_position is not None:  # As in videos: the teleport is not a trail.
            self.trail.clear()
        self.trail.append(self.position())
        self._frame = None

    def position(self) -> np.ndarray:
        """The agent's (x, y) in metres now."""
        return np.asarray(self.timestep.observation["position"], dtype=np.float64)

    def frame(self, size: int) -> np.ndarray:
        """The egocentric view beside the map with the trail, (size, 2 * size, 3) uint8."""
        if self._frame is None or self._frame.shape[0] != size:
            obs = self.timestep.observation
            top_down = self.env.task.render_top_down(self.env.physics,
                                                     min(size, nav_maze.MAX_IMAGE_SIZE))
            self._frame = compose_frame(obs["rgb"], top_down, self.position(), float(obs["yaw"]),
                                        self.env.task.maze.extent, np.array(self.trail), size)
        return self._frame

    def status(self) -> str:
        """The status line: episode, step count, reward, goals, apples."""
        e = self.episode
        over = "  (time up: move for a new episode)" if self.timestep.last() else ""
        return (f"episode {self.summary['episodes']}   step {e['steps']}/{self.env.task.episode_steps}"
                f"   reward {e['reward']:.1f}   goals {e['goals']}   apples {e['apples']}{over}")

    def title(self) -> str:
        """The window title: the map and the status line."""
        task = self.env.task
        where = f"{task.map_set} map {task.map_id}" if task.map_set is not None else "hand-made maze"
        return f"mjnav play: {where} | {self.status()}"


def play(env: dm_env.Environment, keys: Iterable[Iterable[int]] | None = None,
         size: int = DEFAULT_SIZE, fps: float | None = None) -> dict:
    """Opens a window on nav_maze ``env`` and steps it with the keyboard until Esc/Q or closing.

    ``keys`` replaces the keyboard with scripted frames (see the module docstring and
    :func:`parse_script`); the loop then ends when they do.  ``size`` is the height in pixels
    of each view (the window starts at 2 * size wide; resizing it rescales the views); ``fps``
    the frames per second, and so the steps per second while a key is held (default: real time,
    ``1 / env.control_timestep()``).  The env is reset first; it is not closed.

    Returns ``{"steps", "episodes", "total_reward", "goals", "apples"}`` over the whole session,
    and ``"episode_steps"``, ``"episode_reward"``, ``"position"`` ([x, y] metres) and ``"yaw"``
    (radians) of the last episode as it was left.  RenderError when no window can open.
    """
    size = check_int("size", size, MIN_SIZE, MAX_SIZE)
    if fps is None:
        fps = 1.0 / env.control_timestep()
    else:
        fps = check_number("fps", fps, 0.0, MAX_FPS, low_open=True)
    game = _Game(env)
    window = _Window(size, game.title())
    try:
        read = _Keyboard(window.handle).read if keys is None else _scripted(keys).__next__
        deadline = time.monotonic()
        while True:
            view = window.view_size()
            window.show(game.frame(view) if view else None, game.status(), game.title())
            deadline = max(deadline + 1.0 / fps, time.monotonic())
            window.wait_until(deadline)
            try:
                frame = read()
            except StopIteration:  # The script has ended.
                break
            if window.should_close() or any(k in QUIT_KEYS for k in frame.pressed):
                break
            if any(k in RESET_KEYS for k in frame.pressed):
                game.new_episode()
                continue
            action = action_for(frame.held, env.task.action_names)
            if action is not None:
                game.step(action)
    finally:
        window.close()
    obs = game.timestep.observation
    return {**game.summary, "total_reward": round(game.summary["total_reward"], 6),
            "episode_steps": game.episode["steps"], "episode_reward": round(game.episode["reward"], 6),
            "position": game.position().tolist(), "yaw": float(obs["yaw"])}
