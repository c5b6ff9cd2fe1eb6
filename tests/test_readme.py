"""The README's snippets run as they are written.

Two README subsections are found by their headings and their fenced code blocks run for real:

* "With Stable-Baselines3, Shimmy and gymnasium wrappers": each ``python`` block runs, in
  order, in one fresh interpreter (as a user pasting them would), in a temporary directory; after
  each block the test checks what it made (the video's frames, the trained model, Shimmy's
  observation beside ``mjnav.gym``'s for the same seed).
* "On a Ray cluster": the ``bash`` block's four commands run on a real single-node cluster that
  the test starts and stops itself (free ports, a temporary directory and token), with a
  two-trial preset in place of ``smoke``.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from mjnav import experiments
from mjnav.backends import LocalBackend
from procfs import alive

README = Path(__file__).resolve().parents[1] / "README.md"
SB3_SECTION = "### With Stable-Baselines3, Shimmy and gymnasium wrappers"
RAY_SECTION = "### On a Ray cluster"


@dataclass(frozen=True)
class Block:
    """One fenced code block of the README: its language, its text, the README line it starts on."""

    lang: str
    code: str
    line: int


def section_blocks(heading: str, text: str | None = None) -> list[Block]:
    """The fenced code blocks under ``heading`` (a whole README line, e.g. ``"### Gymnasium"``), up
    to the next heading of the same or a higher level.

    Lines inside fences are never headings (a bash comment starts with ``#`` too).
    """
    lines = (README.read_text(encoding="utf-8") if text is None else text).splitlines()
    level = len(heading) - len(heading.lstrip("#"))
    blocks, inside, fence, start, body = [], False, "", 0, []
    in_fence = False
    for number, line in enumerate(lines, start=1):
        if line.startswith("```"):
            if not in_fence:
                in_fence, fence, start, body = True, line[3:].strip(), number + 1, []
            else:
                in_fence = False
                if inside:
                    blocks.append(Block(fence, "\n".join(body) + "\n", start))
            continue
        if in_fence:
            body.append(line)
            continue
        match = re.match(r"(#+)\s", line)
        if match:
            if line.strip() == heading:
                inside = True
            elif inside and len(match.group(1)) <= level:
                break
    if not inside:
        raise AssertionError(f"README.md has no heading {heading!r}")
    return blocks


def test_section_blocks_finds_only_the_sections_fences():
    """The extractor's own known answers: a section's blocks with their first lines, a bash
    comment inside a fence not taken for a heading, the section ended by the next heading."""
    text = textwrap.dedent("""\
        ## Top
        ### A
        ```python
        x = 1
        ```
        ```bash
        # not a heading: a comment inside a fence
        echo hi
        ```
        #### A's subsection
        ```python
        y = 2
        ```
        ### B
        ```python
        z = 3
        ```
        """)
    assert section_blocks("### A", text) == [
        Block("python", "x = 1\n", 4),
        Block("bash", "# not a heading: a comment inside a fence\necho hi\n", 7),
        Block("python", "y = 2\n", 12)]
    assert section_blocks("### B", text) == [Block("python", "z = 3\n", 16)]
    with pytest.raises(AssertionError, match="no heading"):
        section_blocks("### C", text)


# ---- Stable-Baselines3, Shimmy, gymnasium wrappers -------------------------------------------

# Run in the README blocks' namespace after each block, in order: what the block should have made.
SB3_CHECKS = [
    # Wrappers and RecordVideo: the stacked grey frames, and the episode's video at render_size
    # 128, written on close.  RecordVideo films 101 frames (the reset's and 100 steps'); MoviePy
    # 2.2.1 writes int(duration * fps) of them, its duration a float sum of 101 x 1/12 s that
    # falls just short of 101/12 s (moviepy/video/io/ImageSequenceClip.py, Clip.iter_frames), so
    # 100 frames: the last one is dropped.
    """
import imageio, numpy as np
assert obs.shape == (4, 32, 32) and obs.dtype == np.uint8, (obs.shape, obs.dtype)
assert truncated and not terminated  # episode_steps=100: the 100th step truncates.
# Iterated, not list(reader): the reader's len() is sys.maxsize for a stream of unknown length.
frames = np.stack([frame for frame in imageio.get_reader("videos/rl-video-episode-0.mp4",
                                                         format="FFMPEG")])
assert int(sum([1 / 12] * 101) * 12) == 100
assert frames.shape == (100, 128, 128, 3), frames.shape
assert frames.std() > 10, "a blank video"
""",
    # PPO: exactly the budget it was given, a finite evaluation, a saved file that loads and acts.
    """
import math, os
assert os.path.isfile("ppo_mjnav.zip")
assert model.num_timesteps == 256  # The loaded model is the trained one: its 256 steps, no more.
assert math.isfinite(mean_reward) and std_reward >= 0
actions, _ = model.predict(venv.reset(), deterministic=True)
assert actions.shape == (2,) and all(0 <= a < 4 for a in actions)
assert venv.observation_space.shape == (64, 64, 12)
venv.close()
""",
    # Shimmy: the suite's observations and rewards, equal to mjnav.gym's for the same seed and
    # action (both put the seed in the task's RandomState), and a frame from the top camera.
    """
import gymnasium, numpy as np
import mjnav.gym
assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8 and frame.std() > 10
native = gymnasium.make("mjnav/RandomGoalRandomSpawnStaticMap-v0", map_id=127, image_size=64)
native.reset(seed=0)
expected, expected_reward, *_ = native.step(0)
native.close()
for key in ("rgb", "depth", "position", "goal_position", "velocity"):
    np.testing.assert_array_equal(obs[key], expected[key], err_msg=key)
assert np.shape(obs["yaw"]) == () and expected["yaw"].shape == (1,)
assert reward == expected_reward and not terminated and not truncated
""",
]

RUNNER = """
import json, sys
spec = json.load(open(sys.argv[1]))
ns = {"__name__": "__main__"}
for block in spec:
    # Padded so that a traceback names the README's own line numbers.
    exec(compile("\\n" * (block["line"] - 1) + block["code"], block["readme"], "exec"), ns)
    exec(compile(block["check"], "check after README.md line %d" % block["line"], "exec"), ns)
    print("ok: block at README.md line", block["line"], flush=True)
"""


@pytest.mark.slow
def test_sb3_shimmy_and_wrappers_section_runs(tmp_path):
    """The section's python blocks run in order in a fresh interpreter, each followed by its
    check from :data:`SB3_CHECKS`."""
    blocks = section_blocks(SB3_SECTION)
    assert [b.lang for b in blocks] == ["python"] * len(SB3_CHECKS), \
        "the section's blocks changed: update SB3_CHECKS"
    spec = [{"code": b.code, "line": b.line, "readme": str(README), "check": check}
            for b, check in zip(blocks, SB3_CHECKS)]
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    (tmp_path / "runner.py").write_text(RUNNER)
    out = subprocess.run([sys.executable, "runner.py", "spec.json"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-6000:]
    assert out.stdout.count("ok: block") == len(blocks)


# ---- Ray cluster -----------------------------------------------------------------------------

# Two baseline trials with tiny episodes, as tests/test_ray_backend.py uses (a few seconds each).
TINY_PRESET = """
agent = "random"
baselines = ["oracle"]
seeds = [3]
image_size = 16
episode_steps = 40
workers = 1
[train]
steps = 100
[eval]
episodes = 2
[stages]
stages = [5]
maps = [127]
"""

# Every port a head node listens on, which would otherwise default to fixed numbers (6379, 10001,
# 8265, 52365, ...) and collide with another cluster on this machine; `ray start --help` lists
# them.  The node-manager and object-manager ports default to free ones already.
PORT_FLAGS = ("--port", "--ray-client-server-port", "--dashboard-port",
              "--dashboard-agent-listen-port", "--dashboard-agent-grpc-port",
              "--metrics-export-port", "--runtime-env-agent-port")
START_TIMEOUT_S = 60.0


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports that were free a moment ago (bound together, then released)."""
    sockets = [socket.socket() for _ in range(n)]
    try:
        for s in sockets:
            s.bind(("", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def processes_with_env(entry: str) -> list[int]:
    """Live processes whose environment holds ``entry`` ("NAME=value"), zombies left out.

    Ray's processes (GCS, raylet, dashboard, workers) inherit the environment of the ``ray
    start`` that made them, so a value only this test uses finds its cluster and nothing else.
    """
    wanted, found = entry.encode(), []
    for name in os.listdir("/proc"):
        if not name.isdigit() or int(name) == os.getpid():
            continue
        try:
            with open(f"/proc/{name}/environ", "rb") as f:
                if wanted not in f.read().split(b"\0"):
                    continue
        except OSError:  # Gone, or not ours to read.
            continue
        if alive(int(name)):
            found.append(int(name))
    return found


def stop_own_cluster(head: subprocess.Popen | None, marker: str) -> list[int]:
    """Stops the cluster of ``ray start --block`` process ``head``: SIGTERM to it (its Ray node
    then stops the processes it started), then SIGKILL to any process still carrying ``marker``.

    Not ``ray stop``: that stops every Ray process of this user on the machine (it matches them
    by name, ``ray/scripts/scripts.py``), another cluster's included.  Returns the pids that had
    to be killed.
    """
    if head is not None and head.poll() is None:
        head.send_signal(signal.SIGTERM)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
    deadline = time.monotonic() + 10
    while processes_with_env(marker) and time.monotonic() < deadline:
        time.sleep(0.2)
    leftovers = processes_with_env(marker)
    for pid in leftovers:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return leftovers


def readme_ray_commands() -> list[list[str]]:
    """The Ray section's bash commands, split as the shell would, comments dropped."""
    (block,) = [b for b in section_blocks(RAY_SECTION) if b.lang == "bash"]
    return [words for line in block.code.splitlines()
            if (words := shlex.split(line, comments=True))]


def _replace_option(words: list[str], option: str, value: str) -> list[str]:
    i = words.index(option)
    return words[:i + 1] + [value] + words[i + 2:]


@pytest.mark.slow
def test_ray_cluster_section_runs_on_a_real_cluster(tmp_path):
    """The section's commands on a real cluster: refused without a token, the token made, the
    head started, the suite run on it with ``--address auto`` (the local backend's rows), and
    the cluster stopped."""
    token_cmd, start_cmd, suite_cmd, stop_cmd = readme_ray_commands()
    assert token_cmd == ["ray", "get-auth-token", "--generate"]
    assert start_cmd == ["ray", "start", "--head"]
    assert suite_cmd[:2] == ["mjnav", "suite"] and "--out" in suite_cmd
    assert suite_cmd[suite_cmd.index("--backend") + 1] == "ray"
    assert suite_cmd[suite_cmd.index("--address") + 1] == "auto"
    assert stop_cmd == ["ray", "stop"]

    # A short root: Ray's Unix sockets live under it, and a socket path must fit in 108 bytes
    # (sun_path, unix(7)); pytest's tmp_path can be longer.
    root = tempfile.mkdtemp(prefix="mjray", dir="/tmp")
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # RAY_ADDRESS would
    # override "auto" (ray._private.services.get_ray_address_from_environment); RAY_AUTH_* would
    # point at another token.
    env["HOME"] = os.path.join(root, "home")  # ~/.ray/auth_token: this cluster's alone.
    env["RAY_TMPDIR"] = root  # Ray's temp dir: where `ray start` records the address "auto" reads.
    os.makedirs(env["HOME"])
    marker = f"RAY_TMPDIR={root}"
    flags = [f"{flag}={port}" for flag, port in zip(PORT_FLAGS, free_ports(len(PORT_FLAGS)))]
    flags += ["--num-cpus=2", "--disable-usage-stats"]
    head, log = None, open(os.path.join(root, "ray_start.log"), "w")
    try:
        # Without a token the head refuses to start, as the README says.
        refused = subprocess.run(start_cmd + flags, env=env, capture_output=True, text=True,
                                 timeout=120)
        assert refused.returncode != 0
        assert "ray get-auth-token --generate" in refused.stdout + refused.stderr
        assert processes_with_env(marker) == []

        token = subprocess.run(token_cmd, env=env, capture_output=True, text=True, timeout=120)
        assert token.returncode == 0, token.stderr
        token_file = Path(env["HOME"], ".ray", "auth_token")
        assert token.stdout.strip() == token_file.read_text().strip() and len(token.stdout) >= 32

        # --block keeps `ray start` as the parent of the node's processes, so that stopping it
        # stops them (below); it is the README's command otherwise.
        head = subprocess.Popen(start_cmd + ["--block"] + flags, env=env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        address_file = Path(root, "ray", "ray_current_cluster")
        deadline = time.monotonic() + START_TIMEOUT_S
        while not address_file.exists():
            assert head.poll() is None, Path(log.name).read_text()[-3000:]
            assert time.monotonic() < deadline, "ray start --head did not come up"
            time.sleep(0.2)
        gcs_address = address_file.read_text().strip()
        assert gcs_address.endswith(flags[0].split("=")[1])  # --port: the GCS is ours.

        preset = tmp_path / "tiny.toml"
        preset.write_text(TINY_PRESET)
        out_dir = tmp_path / "on_ray"
        suite = _replace_option(_replace_option(suite_cmd, "--preset", str(preset)),
                                "--out", str(out_dir))
        run = subprocess.run(suite, env=env, capture_output=True, text=True, timeout=180)
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
        connected = f"Connecting to existing Ray cluster at address: {gcs_address}"
        assert connected in run.stdout + run.stderr

        trial_ids = sorted(p.name for p in (out_dir / "trials").iterdir())
        assert len(trial_ids) == 2
        for trial_id in trial_ids:
            result = json.loads((out_dir / "trials" / trial_id / "result.json").read_text())
            assert result["status"] == "done" and result["backend"].startswith("ray")
        # Each trial ran in a worker of this cluster: Ray's worker logs name their tasks.
        logs = Path(root, "ray", "session_latest", "logs")
        task_names = set()
        for path in logs.glob("worker-*.out"):
            task_names |= set(re.findall(r"^:task_name:(\S+)$", path.read_text(), re.MULTILINE))
        assert {f"mjnav-trial-{t}" for t in trial_ids} <= task_names, task_names

        # The same rows as the local backend gives for the same preset (seeded episodes).
        local = experiments.run_suite(preset, tmp_path / "local", LocalBackend(), log=[].append)
        assert not local.not_done
        assert ((out_dir / "summary.csv").read_text()
                == (tmp_path / "local" / "summary.csv").read_text())
    finally:
        killed = stop_own_cluster(head, marker)
        log.close()
        shutil.rmtree(root, ignore_errors=True)
    assert killed == [], f"processes of the cluster outlived its head: {killed}"
    assert processes_with_env(marker) == []
