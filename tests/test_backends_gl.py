"""One seeded episode rendered under each OpenGL backend gives the same pixels.

Each backend runs in its own fresh interpreter with ``MUJOCO_GL`` set in its environment before
mjnav (and so MuJoCo) is imported, as a user would choose it.  The subprocess renders the same
seeded episode (the egocentric RGB and depth of every step and the top-down ``render()``), saves
the frames, and reports which GL libraries the process mapped and which renderer it drew with.

The frames are compared bit for bit: EGL, OSMesa and GLFW (under Xvfb) are three ways into the
same Mesa rasteriser here (llvmpipe, whose output does not depend on the window-system layer
above it), and that was measured to give identical frames.  For that to hold on any machine, EGL
is pointed at Mesa's vendor library: on a machine with an NVIDIA driver, libglvnd would otherwise
pick the GPU, a different rasteriser (``__EGL_VENDOR_LIBRARY_FILENAMES`` chooses the vendor
libraries: https://gitlab.freedesktop.org/glvnd/libglvnd/-/blob/master/src/EGL/icd_enumeration.md).
"""

from __future__ import annotations

import ctypes.util
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

# Mesa's EGL vendor file, where Debian's libegl-mesa0 installs it.
MESA_EGL_VENDOR = "/usr/share/glvnd/egl_vendor.d/50_mesa.json"
ACTIONS = [0, 0, 2, 0, 3, 0, 1]  # forward, forward, left, forward, right, forward, back

EPISODE = """
import json, re, sys

import gymnasium
import numpy as np

import mjnav
import mjnav.gym

env = gymnasium.make("mjnav/RandomGoalRandomSpawnStaticMap-v0", map_id=127, image_size=32,
                     episode_steps=20, render_mode="rgb_array", render_size=48)
obs, _ = env.reset(seed=5)
rgb, depth, top = [obs["rgb"]], [obs["depth"]], [env.render()]
for action in json.loads(sys.argv[2]):
    obs, *_ = env.step(action)
    rgb.append(obs["rgb"]); depth.append(obs["depth"]); top.append(env.render())
# The GL libraries that rendering loaded, read before PyOpenGL (below) loads any of its own.
with open("/proc/self/maps") as maps:
    libs = sorted({line.split()[-1].rsplit("/", 1)[-1] for line in maps
                   if re.search(r"/lib(EGL|OSMesa|GLX)[^/]*\\.so", line)})
from OpenGL import GL  # The context that just rendered is current in this thread.
renderer = GL.glGetString(GL.GL_RENDERER).decode()
env.close()
np.savez(sys.argv[1] + ".npz", rgb=np.stack(rgb), depth=np.stack(depth), top=np.stack(top))
with open(sys.argv[1] + ".json", "w") as f:
    json.dump({"backend": mjnav.GL_BACKEND, "renderer": renderer, "libs": libs}, f)
"""


def render_episode(backend: str, tmp_path, wrapper: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """Runs :data:`EPISODE` with ``MUJOCO_GL=backend`` in a fresh process; its frames and facts."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = backend
    if backend == "egl" and os.path.exists(MESA_EGL_VENDOR):
        env["__EGL_VENDOR_LIBRARY_FILENAMES"] = MESA_EGL_VENDOR
    script = tmp_path / "episode.py"
    script.write_text(EPISODE)
    stem = str(tmp_path / backend)
    out = subprocess.run([*wrapper, sys.executable, str(script), stem, json.dumps(ACTIONS)],
                         env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, f"MUJOCO_GL={backend}: {out.stderr[-3000:]}"
    with np.load(stem + ".npz") as frames:
        arrays = {k: frames[k] for k in frames.files}
    with open(stem + ".json") as f:
        return arrays, json.load(f)


@pytest.fixture(scope="module")
def egl(tmp_path_factory):
    """The reference: the episode under the default backend."""
    frames, facts = render_episode("egl", tmp_path_factory.mktemp("egl"))
    assert facts["backend"] == "egl"
    assert any(lib.startswith("libEGL") for lib in facts["libs"]), facts
    assert not any(lib.startswith("libOSMesa") for lib in facts["libs"]), facts
    n = len(ACTIONS) + 1
    assert frames["rgb"].shape == (n, 32, 32, 3) and frames["depth"].shape == (n, 32, 32)
    assert frames["top"].shape == (n, 48, 48, 3)
    # Not a trivially equal pair of blank episodes: the frames have content and the view moves.
    assert frames["rgb"].std() > 10 and frames["top"].std() > 10
    assert not np.array_equal(frames["rgb"][0], frames["rgb"][-1])
    assert np.all(np.isfinite(frames["depth"])) and frames["depth"].min() > 0
    return frames, facts


def assert_same_frames(frames: dict, reference: dict) -> None:
    """Every frame of every kind equal to the reference's, bit for bit."""
    assert frames.keys() == reference.keys()
    for key in reference:
        np.testing.assert_array_equal(frames[key], reference[key], err_msg=key)


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None,
                    reason="OSMesa is not installed: apt-get install libosmesa6 (.ci/run does)")
def test_osmesa_renders_the_same_frames_as_egl(tmp_path, egl):
    """MUJOCO_GL=osmesa: drawn through libOSMesa, not EGL, and every frame equals EGL's."""
    reference, egl_facts = egl
    frames, facts = render_episode("osmesa", tmp_path)
    assert facts["backend"] == "osmesa"
    # OSMesa really drew them: its library is loaded and EGL's is not.
    assert any(lib.startswith("libOSMesa") for lib in facts["libs"]), facts
    assert not any(lib.startswith("libEGL") for lib in facts["libs"]), facts
    assert facts["renderer"] == egl_facts["renderer"] and "llvmpipe" in facts["renderer"], \
        (facts, egl_facts)
    assert_same_frames(frames, reference)


@pytest.mark.skipif(shutil.which("xvfb-run") is None,
                    reason="GLFW needs a display: apt-get install xvfb xauth (.ci/run does)")
def test_glfw_under_xvfb_renders_the_same_frames_as_egl(tmp_path, egl):
    """MUJOCO_GL=glfw on a virtual X display: drawn through GLX, and every frame equals EGL's."""
    reference, egl_facts = egl
    # -a: the first free display number; the screen only has to exist, nothing is shown.
    frames, facts = render_episode("glfw", tmp_path, ("xvfb-run", "-a", "-s", "-screen 0 64x64x24"))
    assert facts["backend"] == "glfw"
    assert any(lib.startswith("libGLX") for lib in facts["libs"]), facts
    assert not any(lib.startswith(("libEGL", "libOSMesa")) for lib in facts["libs"]), facts
    assert facts["renderer"] == egl_facts["renderer"], (facts, egl_facts)
    assert_same_frames(frames, reference)
