"""mjnav.video and the ``mjnav video`` command: frame layout, overlay, formats and errors."""

import os
import subprocess
import sys

import imageio
import numpy as np
import pytest

from mjnav import cli, suite, video

STAGE = "static_goal_static_spawn_static_map"
EPISODE_STEPS = 12
SIZE = 64


@pytest.fixture(scope="module")
def env():
    env = suite.load("nav_maze", STAGE, {"image_size": 32, "episode_steps": EPISODE_STEPS,
                                         "random": 0})
    yield env
    env.close()


class CountingAgent:
    """Cycles through the actions; counts its resets."""

    def __init__(self):
        self.resets = 0
        self._t = 0

    def reset(self):
        self.resets += 1

    def act(self, timestep):
        self._t += 1
        return self._t % 4


def turn_left(timestep):
    return 2  # Every frame differs, so Pillow merges none of the gif's frames.


def _bluish(image):
    image = image.astype(int)
    return (image[..., 2] - np.maximum(image[..., 0], image[..., 1])) > 60


def test_world_to_pixel_matches_rendered_agent_disc(env):
    env.reset()
    maze = env.task.maze
    size = 128
    # Cells where neither the goal nor an apple (both drawn over the agent) is near.
    clear = [c for c in maze.reachable_cells
             if np.hypot(*(np.array(maze.cell_center(*c)) - env.task.goal_xy)) > 1.5
             and all(np.hypot(*(np.array(maze.cell_center(*c)) - a)) > 0.8
                     for a in env.task.apple_positions)]
    assert len(clear) >= 4
    far = maze.cell_center(*clear[-1])
    for cell in clear[:3]:
        xy = np.array(maze.cell_center(*cell)) + (0.2, -0.1)
        env.physics.place_agent(far, 0.0)
        without = env.task.render_top_down(env.physics, size)
        env.physics.place_agent(tuple(xy), 0.0)
        with_agent = env.task.render_top_down(env.physics, size)
        disc = (np.abs(with_agent.astype(int) - without).sum(-1) > 30) & _bluish(with_agent)
        rows, cols = np.nonzero(disc)
        assert len(rows) > 10
        col, row = video.world_to_pixel(xy, maze.extent, size)
        assert abs(cols.mean() + 0.5 - col) < 1.0 and abs(rows.mean() + 0.5 - row) < 1.0


def test_world_to_pixel_on_a_wide_maze():
    # A maze 11 m wide and 7 m high: the view spans 11 m both ways, centred on the maze.
    np.testing.assert_allclose(video.world_to_pixel((5.5, 3.5), (11, 7), 110), (55, 55))
    np.testing.assert_allclose(video.world_to_pixel([(0, 3.5), (11, 0)], (11, 7), 110),
                               [(0, 55), (110, 90)])


def test_compose_frame_layout_agent_heading_and_trail():
    rng = np.random.default_rng(0)
    ego = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    top = np.full((SIZE, SIZE, 3), 128, np.uint8)
    extent = (8.0, 8.0)  # 8 px per metre.
    trail = [np.array([(1.5, 1.5), (3.5, 1.5)]), np.array([(1.5, 6.5), (3.5, 6.5)])]
    frame = video.compose_frame(ego, top, (4.0, 4.0), 0.0, extent, trail, size=SIZE)
    assert frame.shape == (SIZE, 2 * SIZE, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame[:, :SIZE], ego.repeat(2, 0).repeat(2, 1))
    right = frame[:, SIZE:]

    def at(x, y):
        col, row = np.floor(video.world_to_pixel((x, y), extent, SIZE)).astype(int)
        return tuple(right[row, col])

    assert at(4.0, 4.0) == video.AGENT_COLOR
    assert at(4.4, 4.0) == video.HEADING_COLOR  # Yaw 0 points along +x ...
    assert at(3.6, 4.0) != video.HEADING_COLOR  # ... not behind the agent.
    assert at(2.5, 1.5) == video.TRAIL_COLOR and at(2.5, 6.5) == video.TRAIL_COLOR
    assert at(2.5, 4.0) == (128, 128, 128)  # The two polylines are not joined.
    assert at(6.0, 6.0) == (128, 128, 128)
    up = video.compose_frame(ego, top, (4.0, 4.0), np.pi / 2, extent, size=SIZE)[:, SIZE:]
    col, row = np.floor(video.world_to_pixel((4.0, 4.4), extent, SIZE)).astype(int)
    assert tuple(up[row, col]) == video.HEADING_COLOR  # +y is up in the image.
    with pytest.raises(ValueError, match="square"):
        video.compose_frame(ego, top[:, :40], (4.0, 4.0), 0.0, extent)


def test_record_gif(env, tmp_path):
    out = tmp_path / "run.gif"
    summary = video.record_episode(env, turn_left, 30, out, size=SIZE, fps=12)
    assert summary["steps"] == 30 and summary["episodes"] == 3  # Resets after steps 12 and 24.
    assert summary["frames"] == 30 + 3
    frames = imageio.mimread(out)
    assert len(frames) == summary["frames"]
    assert frames[0].shape[:2] == (SIZE, 2 * SIZE)
    assert os.listdir(tmp_path) == ["run.gif"]  # No temporary file left behind.


def test_record_mp4_resets_the_agent(env, tmp_path):
    out = tmp_path / "run.mp4"
    agent = CountingAgent()
    summary = video.record_episode(env, agent, 30, out, size=SIZE)
    assert agent.resets == summary["episodes"] == 3
    reader = imageio.get_reader(out, format="FFMPEG")
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == summary["frames"] == 33
    assert frames[0].shape == (SIZE, 2 * SIZE, 3)


def test_bad_extension_and_failed_runs_leave_no_file(env, tmp_path):
    with pytest.raises(ValueError, match=r"'\.avi'.*\.mp4, \.gif"):
        video.record_episode(env, turn_left, 5, tmp_path / "run.avi")
    with pytest.raises(ValueError, match="odd"):
        video.record_episode(env, turn_left, 5, tmp_path / "run.mp4", size=65)
    old = tmp_path / "old.gif"
    old.write_bytes(b"previous video")

    def broken(timestep, calls=[]):
        calls.append(1)
        if len(calls) > 3:
            raise RuntimeError("policy failed")
        return 0

    with pytest.raises(RuntimeError, match="policy failed"):
        video.record_episode(env, broken, 10, old, size=SIZE)
    assert old.read_bytes() == b"previous video"
    assert sorted(os.listdir(tmp_path)) == ["old.gif"]


def test_an_unwritable_directory_is_named_with_the_video(env):
    # /proc takes no new files, even from root (for whom permission bits do not apply).
    with pytest.raises(OSError, match=r"cannot write the video /proc/run\.gif: .* \(in /proc\)"):
        video.record_episode(env, turn_left, 5, "/proc/run.gif", size=SIZE)


def test_parse_ids():
    assert cli.parse_ids("1-3,7, 2") == [1, 2, 3, 7]
    for bad in ("", "3-1", "a-4", "1,,2"):
        with pytest.raises(ValueError):
            cli.parse_ids(bad)
    with pytest.raises(ValueError, match="'1-100000000' holds 100000000 ids; a range may hold at most 100000"):
        cli.parse_ids("1-100000000")                   # refused before building 10^8 ids


def _mjnav(*args, cwd):
    return subprocess.run([sys.executable, "-m", "mjnav", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def test_cli_video_writes_the_file(tmp_path):
    result = _mjnav("video", "--task", STAGE, "--map-set", "09x09-training", "--map", "127",
                    "--policy", "random", "--steps", "20", "--size", str(SIZE),
                    "--image-size", "32", "--fps", "12", "--seed", "1", "--out", "run.mp4",
                    cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "wrote run.mp4" in result.stdout
    reader = imageio.get_reader(tmp_path / "run.mp4", format="FFMPEG")
    assert reader.count_frames() == 21
    reader.close()


def test_cli_unknown_task_is_one_line_and_status_2(tmp_path):
    result = _mjnav("video", "--task", "no_such_task", "--out", "run.mp4", cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mjnav: error:") and "no_such_task" in lines[0]
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize("args, needle", [
    (["--out", "run.avi"], ".avi"),
    (["--out", "run.mp4", "--map", "5000"], "5000"),
    (["--out", "run.mp4", "--policy", "nobody"], "nobody"),
    (["--out", "run.mp4", "--steps", "many"], "many"),
])
def test_cli_bad_values_exit_2(args, needle, capsys, tmp_path):
    assert cli.main(["video", "--task", STAGE, *[str(tmp_path / a) if a.startswith("run.") else a
                                                 for a in args]]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mjnav: error:") and needle in err[0]


def test_cli_map_flags_must_fit_the_stage(capsys):
    assert cli.main(["video", "--task", "random_goal_random_spawn_random_map", "--map", "3",
                     "--out", "x.mp4"]) == 2
    assert "--train-maps" in capsys.readouterr().err
    assert cli.main(["video", "--task", "random_goal_random_spawn_random_map",
                     "--train-maps", "9-2", "--out", "x.mp4"]) == 2
    assert "'9-2'" in capsys.readouterr().err
