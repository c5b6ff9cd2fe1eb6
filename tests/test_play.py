"""mjnav.play and ``mjnav play``: key scripts and bindings, the no-display error, and the real
window under an Xvfb server that these tests start (scripted keys through the play loop, and
real key events through the X server when xdotool is installed)."""

import inspect
import json
import os
import re
import select
import shutil
import subprocess
import sys
import time

import glfw
import numpy as np
import pytest

from mjnav import cli, play, suite
from mjnav._gl import RenderError
from mjnav.world.geometry import GEOMETRY
from mjnav.suite import nav_maze

STAGE = "static_goal_static_spawn_static_map"
MAP, SEED = 127, 6  # From this spawn the agent faces a corridor at least 5 steps long.
SIZE = 64
FORWARD_STEPS = 5
PAPER4 = tuple(nav_maze.ACTION_SETS["paper4"])
MIROWSKI8 = tuple(nav_maze.ACTION_SETS["mirowski8"])


# ---- key scripts and bindings ----
def test_parse_script_expands_repeats_combinations_and_idle_frames():
    W, A, R = glfw.KEY_W, glfw.KEY_A, glfw.KEY_R
    assert play.parse_script("w*3, a+w*2,none,R,up") == [
        (W,), (W,), (W,), (A, W), (A, W), (), (R,), (glfw.KEY_UP,)]


@pytest.mark.parametrize("text, message", [
    ("w*3,foo", "unknown key 'foo' in key script frame 'foo'"),
    ("w*x", "bad repeat count in key script frame 'w*x'"),
    ("w*0", "out of range"),
    ("", "a key script must be frames"),
])
def test_parse_script_names_the_bad_value(text, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        play.parse_script(text)


def test_keys_map_to_actions_by_name():
    W, S, A, D, Z = glfw.KEY_W, glfw.KEY_S, glfw.KEY_A, glfw.KEY_D, glfw.KEY_Z
    for keys, name in [((W,), "forward"), ((glfw.KEY_UP,), "forward"), ((S,), "backward"),
                       ((glfw.KEY_LEFT,), "turn_left"), ((D,), "turn_right"),
                       ((W, A), "turn_left"), ((A, W), "forward")]:  # The key pressed last wins.
        assert play.action_for(keys, PAPER4) == PAPER4.index(name), keys
    assert play.action_for((Z,), PAPER4) is None  # No strafing in paper4.
    assert play.action_for((glfw.KEY_R,), PAPER4) is None
    assert play.action_for((), PAPER4) is None
    # mirowski8: strafing, and held forward + turn give the combined action in either order.
    assert play.action_for((Z,), MIROWSKI8) == MIROWSKI8.index("strafe_left")
    assert play.action_for((A, W), MIROWSKI8) == MIROWSKI8.index("forward_turn_left")
    assert play.action_for((W, D), MIROWSKI8) == MIROWSKI8.index("forward_turn_right")


def test_key_help_names_the_keys_of_the_action_set():
    assert play.key_help(PAPER4) == ("keys: W/Up forward, S/Down backward, A/Left turn left, "
                                     "D/Right turn right; R new episode, Esc/Q quit")
    assert "Z strafe left, X strafe right" in play.key_help(MIROWSKI8)
    assert "W+A forward turn left, W+D forward turn right" in play.key_help(MIROWSKI8)


# ---- errors ----
def test_without_a_display_play_says_so_in_one_line(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["play", "--task", STAGE]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("mjnav: error: play needs a display")
    assert "run it under a desktop or xvfb-run" in err


def test_a_display_that_does_not_answer_is_one_line(monkeypatch, capsys):
    unused = next(n for n in range(900, 1000) if not os.path.exists(f"/tmp/.X11-unix/X{n}"))
    monkeypatch.setenv("DISPLAY", f":{unused}")
    assert cli.main(["play", "--task", STAGE, "--image-size", "16", "--script", "w"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"mjnav: error: GLFW could not start on DISPLAY=':{unused}'"), err


def test_osmesa_is_refused_before_the_env_is_built(monkeypatch, capsys):
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    with pytest.raises(RenderError, match="set MUJOCO_GL=glfw"):
        play.check_window()
    assert cli.main(["play", "--task", STAGE]) == 1
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("mjnav: error: play cannot show a window with MUJOCO_GL='osmesa'")


# ---- the window under Xvfb ----
def _read_line(fd: int, timeout: float) -> str:
    line = b""
    deadline = time.monotonic() + timeout
    while not line.endswith(b"\n"):
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        chunk = os.read(fd, 16) if ready else b""
        if not chunk:
            break
        line += chunk
    return line.decode()


@pytest.fixture(scope="module")
def xvfb(tmp_path_factory):
    """An Xvfb server of our own: ``{"DISPLAY": ":N", "screen": path of its framebuffer}``."""
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb xauth; .ci/run installs it)")
    fbdir = tmp_path_factory.mktemp("xvfb")
    read_fd, write_fd = os.pipe()
    # -displayfd: Xvfb takes the first free display number itself and writes it once it accepts
    # clients, so there is neither a race for the number nor a wait for the socket.  -fbdir
    # keeps the screen in an XWD file, for checking what the window shows.
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "640x480x24", "-nolisten", "tcp",
         "-fbdir", str(fbdir)], pass_fds=(write_fd,), stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    os.close(write_fd)
    number = _read_line(read_fd, timeout=30).strip()
    os.close(read_fd)
    if not number.isdigit():
        server.kill()
        pytest.fail(f"Xvfb did not start (exit status {server.poll()})")
    yield {"DISPLAY": f":{number}", "screen": fbdir / "Xvfb_screen0"}
    server.terminate()
    server.wait(timeout=10)


def _run(xvfb, args):
    return subprocess.run([sys.executable, *args], env={**os.environ, "DISPLAY": xvfb["DISPLAY"]},
                          capture_output=True, text=True, timeout=120)


def xwd_rgb(path) -> np.ndarray:
    """The (height, width, 3) RGB image of an XWD file of a 24-bit TrueColor screen."""
    data = open(path, "rb").read()
    header = np.frombuffer(data[:100], ">u4")  # XWDFileHeader (X11/XWDFile.h), 25 CARD32s.
    header_size, width, height, bytes_per_line, ncolors = (int(header[i]) for i in (0, 4, 5, 12, 19))
    start = header_size + 12 * ncolors  # Past the window name and the colormap (XWDColor).
    pixels = np.frombuffer(data[start:start + bytes_per_line * height], np.uint8)
    return pixels.reshape(height, bytes_per_line // 4, 4)[:, :width, 2::-1]  # BGRX -> RGB.


# Runs the play loop on the real window with scripted keys (forward N times, then R and forward
# twice); after the N steps it waits until the screen shows the views and saves both.
CHILD = '''
import json, sys, time
import numpy as np
from mjnav import play, suite, video
''' + inspect.getsource(xwd_rgb) + '''

screen, out, stage = sys.argv[1:4]
map_id, seed, forward, size = map(int, sys.argv[4:])
env = suite.load("nav_maze", stage, {"map_id": map_id, "random": seed, "image_size": 16})
seen = {}

def keys():
    yield from play.parse_script(f"w*{forward}")
    obs = env.task.get_observation(env.physics)
    seen["position"] = obs["position"].tolist()
    views = video.compose_frame(obs["rgb"], env.task.render_top_down(env.physics, size),
                                obs["position"], float(obs["yaw"]), env.task.maze.extent, size=size)
    deadline = time.monotonic() + 10  # Until the X server has drawn the last frame.
    while not np.array_equal((shot := xwd_rgb(screen))[:size, :size], views[:, :size]) \\
            and time.monotonic() < deadline:
        time.sleep(0.05)
    np.savez(out, shot=shot, views=views)
    yield from play.parse_script("r,w*2")

summary = play.play(env, keys=keys(), size=size, fps=500)
print(json.dumps({**summary, "seen": seen}))
'''


def _reference_positions():
    """Where the agent is after 5 forward steps, and after a reset and 2 more, without a window."""
    env = suite.load("nav_maze", STAGE, {"map_id": MAP, "random": SEED, "image_size": 16})
    try:
        start = env.reset().observation
        for _ in range(FORWARD_STEPS):
            after_forward = env.step(PAPER4.index("forward")).observation
        env.reset()
        for _ in range(2):
            last = env.step(PAPER4.index("forward")).observation
    finally:
        env.close()
    return start, after_forward, last


def test_scripted_keys_drive_the_real_window(xvfb, tmp_path):
    out = tmp_path / "screen.npz"
    result = _run(xvfb, ["-c", CHILD, str(xvfb["screen"]), str(out), STAGE,
                         *map(str, (MAP, SEED, FORWARD_STEPS, SIZE))])
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.splitlines()[-1])
    start, after_forward, last = _reference_positions()
    # The same steps as without a window, from the same seed: identical positions.
    np.testing.assert_array_equal(summary["seen"]["position"], after_forward["position"])
    np.testing.assert_array_equal(summary["position"], last["position"])
    # 5 forward steps down the corridor, straight: the velocity servo takes the first steps to
    # reach 2.2 m/s (0.125, 0.173, 0.176 m...), so more than 4 and less than 5 full steps.
    yaw = float(start["yaw"])
    moved = np.asarray(after_forward["position"], float) - np.asarray(start["position"], float)
    along = moved @ [np.cos(yaw), np.sin(yaw)]
    step = GEOMETRY.forward_speed * GEOMETRY.control_timestep
    assert (FORWARD_STEPS - 1) * step < along < FORWARD_STEPS * step
    assert abs(moved @ [-np.sin(yaw), np.cos(yaw)]) < 1e-3
    # R started a new episode: its step count restarted.
    assert (summary["steps"], summary["episodes"], summary["episode_steps"]) == (7, 2, 2)
    # The window (at the screen's top left) shows the egocentric view beside the map, and the
    # status bar below them has text.
    saved = np.load(out)
    shot, views = saved["shot"], saved["views"]
    np.testing.assert_array_equal(shot[:SIZE, :SIZE], views[:, :SIZE])
    same_map = (shot[:SIZE, SIZE:2 * SIZE] == views[:, SIZE:]).all(-1).mean()
    assert same_map > 0.95  # All but the trail, which only the window draws.
    assert shot[SIZE:SIZE + 20, :2 * SIZE].std() > 10


def test_mjnav_play_with_a_script(xvfb):
    result = _run(xvfb, ["-m", "mjnav", "play", "--task", STAGE, "--map", str(MAP), "--seed",
                         str(SEED), "--image-size", "16", "--size", str(SIZE), "--fps", "500",
                         "--script", "w*3,r,w*2,q,w*9"])
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == play.key_help(PAPER4)
    # Q quit before the last 9 frames; R restarted the episode's step count.
    assert lines[-1].startswith("played 5 steps in 2 episode(s):"), lines[-1]
    assert "the last episode at step 2," in lines[-1]


def _state(xvfb, window: str) -> tuple[int, int]:
    """(episode, step) from the window's title, read through the X server."""
    title = subprocess.run(["xdotool", "getwindowname", window], capture_output=True, text=True,
                           env={**os.environ, "DISPLAY": xvfb["DISPLAY"]}).stdout
    match = re.search(r"episode (\d+)\s+step (\d+)/", title)
    return (int(match[1]), int(match[2])) if match else (0, 0)


def _wait_state(xvfb, window: str, done, timeout: float = 20) -> tuple[int, int]:
    deadline = time.monotonic() + timeout
    while not done(state := _state(xvfb, window)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert done(state), state
    return state


def test_real_key_events_through_the_x_server(xvfb):
    if shutil.which("xdotool") is None:
        pytest.skip("xdotool is not installed (apt-get install xdotool): no real key events")
    child = ("import json; from mjnav import play, suite; "
             f"env = suite.load('nav_maze', '{STAGE}', {{'map_id': {MAP}, 'random': {SEED}, "
             "'image_size': 16}); print(json.dumps(play.play(env, size=64, fps=25)))")
    env = {**os.environ, "DISPLAY": xvfb["DISPLAY"]}
    proc = subprocess.Popen([sys.executable, "-c", child], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)

    def xdotool(*args):
        subprocess.run(["xdotool", *args], env=env, check=True, capture_output=True, timeout=30)

    try:
        found = subprocess.run(["xdotool", "search", "--sync", "--onlyvisible", "--name", "^mjnav play"],
                               env=env, capture_output=True, text=True, timeout=60)
        window = found.stdout.split()[0]
        xdotool("windowfocus", "--sync", window)
        _wait_state(xvfb, window, lambda s: s == (1, 0))
        for n in (1, 2):  # A tap shorter than a frame is one step.
            xdotool("keydown", "w", "keyup", "w")
            _wait_state(xvfb, window, lambda s: s == (1, n))
        xdotool("keydown", "Up")  # Held, it steps every frame.
        _wait_state(xvfb, window, lambda s: s[1] >= 6)
        xdotool("keyup", "Up")
        time.sleep(0.3)  # For the frame that may have read the key before its release.
        held = _state(xvfb, window)
        time.sleep(0.3)
        assert _state(xvfb, window) == held  # Released, it stops.
        xdotool("key", "r")
        _wait_state(xvfb, window, lambda s: s == (2, 0))
        xdotool("key", "Escape")
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout.splitlines()[-1])
    assert (summary["steps"], summary["episodes"], summary["episode_steps"]) == (held[1], 2, 0)
