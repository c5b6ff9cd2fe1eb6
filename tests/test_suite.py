"""The nav_maze dm_control tasks: conformance, rules, randomisation and physics, with real rendering."""

import unittest

import dm_env
import mujoco
import numpy as np
import pytest
from dm_env import test_utils

import mjnav
from mjnav import suite
from mjnav.world import maps, mjcf
from mjnav.world.geometry import GEOMETRY
from mjnav.world.maze import generate
from mjnav.suite import nav_maze

FORWARD, BACKWARD, LEFT, RIGHT = range(4)
STAGES = list(nav_maze.STAGES)

# A corridor with an apple cell in the middle and the goal at the east end.
CORRIDOR = """\
*********
*P A A G*
*********
"""
# A dead-end corridor whose goal sits behind the agent when it faces west.
DEAD_END = """\
*******
*    G*
*P*****
*******
"""


def make(stage="static_goal_static_spawn_static_map", **kwargs):
    kwargs.setdefault("image_size", 32)
    kwargs.setdefault("random", 0)
    return suite.load("nav_maze", stage, kwargs)


def run(env, actions):
    """Steps ``env`` through ``actions``; returns the timesteps."""
    return [env.step(a) for a in actions]


# ---- dm_env conformance, one test class per stage ----
def _conformance_case(stage):
    class Conformance(test_utils.EnvironmentTestMixin, unittest.TestCase):
        def make_object_under_test(self):
            kwargs = {"train_map_ids": [1, 2, 3]} if "random_map" in stage else {}
            return make(stage, episode_steps=15, **kwargs)

        def make_action_sequence(self):
            for _ in range(40):  # Crosses two episode ends.
                yield self.make_action()

    Conformance.__name__ = Conformance.__qualname__ = f"TestConformance_{stage}"
    return Conformance


for _stage in STAGES:
    globals()[f"TestConformance_{_stage}"] = _conformance_case(_stage)


def test_suite_lists_the_five_stages():
    assert suite.ALL_TASKS == tuple(("nav_maze", s) for s in STAGES)
    assert len(STAGES) == 5


def test_observations_match_their_specs():
    env = make(image_size=48)
    ts = env.reset()
    spec = env.observation_spec()
    assert set(ts.observation) == set(spec) == {
        "rgb", "depth", "prev_action", "prev_reward", "velocity", "position", "yaw", "goal_position"}
    for name, value in ts.observation.items():
        spec[name].validate(value)
    assert ts.observation["rgb"].shape == (48, 48, 3)
    assert ts.observation["prev_action"] == -1
    ts = env.step(LEFT)
    assert ts.observation["prev_action"] == LEFT
    assert ts.observation["velocity"][2] > 0  # Turning left: positive yaw rate.
    env.close()


def test_same_seed_gives_identical_observations():
    streams = []
    for _ in range(2):
        env = make("random_goal_random_spawn_static_map", random=7)
        rng = np.random.default_rng(1)
        ts = env.reset()
        obs = [ts.observation]
        for _ in range(30):
            obs.append(env.step(int(rng.integers(4))).observation)
        streams.append(obs)
        env.close()
    for a, b in zip(*streams):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    other = make("random_goal_random_spawn_static_map", random=8)
    assert not np.array_equal(other.reset().observation["goal_position"], streams[0][0]["goal_position"]) or \
        not np.array_equal(other.reset().observation["position"], streams[0][0]["position"])
    other.close()


def _episode_starts(env, n):
    """(goal_position, position, maze text) at the start of ``n`` episodes."""
    out = []
    for _ in range(n):
        ts = env.reset()
        out.append((tuple(ts.observation["goal_position"]), tuple(ts.observation["position"]),
                    env.task.maze.entity))
    return out


@pytest.mark.parametrize("stage", STAGES)
def test_each_stage_randomises_what_its_name_says(stage):
    kwargs = {"train_map_ids": list(range(1, 21))} if "random_map" in stage else {}
    env = make(stage, **kwargs)
    starts = _episode_starts(env, 8)
    goals, spawns, mazes = (len(set(x)) for x in zip(*starts))
    flags = nav_maze.STAGES[stage]
    assert (goals == 1) == flags.static_goal
    assert (spawns == 1) == flags.static_spawn
    assert (mazes == 1) == flags.static_map
    if flags.static_map:
        maze = maps.load("09x09-training", 127)
        if flags.static_goal:
            assert starts[0][0] == maze.cell_center(*maze.goal_cells[0])
        if flags.static_spawn:
            assert starts[0][1] == maze.cell_center(*maze.spawn_cells[0])
    env.close()


def _reach_goal(env):
    """Teleports the agent next to the goal and walks in; returns the goal step's timestep."""
    physics, task = env.physics, env.task
    gx, gy = task.goal_xy
    for yaw in (0.0, np.pi / 2, np.pi, -np.pi / 2):  # Approach from an open neighbour.
        start = (gx - 0.5 * np.cos(yaw), gy - 0.5 * np.sin(yaw))
        if not task.maze.is_wall(task.maze.cell_at(*start)):
            physics.place_agent(start, yaw)
            break
    for _ in range(10):
        ts = env.step(FORWARD)
        if task.last_events.goal:
            return ts
    raise AssertionError("the agent did not reach the goal")


@pytest.mark.parametrize("stage, respawns_vary", [
    ("static_goal_static_spawn_static_map", False),
    ("static_goal_random_spawn_static_map", True),
])
def test_goal_gives_ten_and_respawns(stage, respawns_vary):
    env = make(stage, apple_prob=0.0)
    env.reset()
    maze = env.task.maze
    respawns = []
    for _ in range(6):
        ts = _reach_goal(env)
        assert ts.reward == pytest.approx(10.0, abs=0.21)  # A wall touch may add -0.2.
        events = env.task.last_events
        assert events.respawn_position == pytest.approx(tuple(ts.observation["position"]), abs=1e-6)
        assert maze.cell_at(*ts.observation["position"]) != env.task.goal_cell
        assert ts.observation["prev_reward"] == pytest.approx(ts.reward)
        respawns.append(maze.cell_at(*events.respawn_position))
    if respawns_vary:
        assert len(set(respawns)) > 1
    else:
        assert set(respawns) == {maze.spawn_cells[0]}
    env.close()


def test_apples_are_collected_once_each():
    env = make(maze=CORRIDOR, apple_prob=1.0)
    env.reset()
    assert len(env.task.apple_positions) == 2  # Both A cells (1, 3) and (1, 5).
    env.physics.place_agent(env.task.maze.cell_center(1, 2), 0.0)
    rewards = [ts.reward for ts in run(env, [FORWARD] * 18)]
    assert sum(r == 1.0 for r in rewards) == 2
    assert len(env.task.apple_positions) == 0
    env.physics.place_agent(env.task.maze.cell_center(1, 6), np.pi)  # Walk back over them.
    rewards = [ts.reward for ts in run(env, [FORWARD] * 18)]
    assert 1.0 not in rewards
    env.close()


def test_apple_count_follows_the_papers_rule():
    env = make(apple_prob=0.25)
    env.reset()
    maze = env.task.maze
    candidates = [c for c in maze.apple_cells if c not in (env.task.goal_cell, env.task.spawn_cell)]
    assert len(env.task.apple_positions) == int(np.floor(0.25 * len(candidates) + 0.5))
    no_apples = make(apple_prob=0.0)
    no_apples.reset()
    assert len(no_apples.task.apple_positions) == 0
    env.close()
    no_apples.close()


def test_wall_penalty_only_while_touching():
    env = make(maze=CORRIDOR, apple_prob=0.0)
    env.reset()
    env.physics.place_agent(env.task.maze.cell_center(1, 2), np.pi)  # Facing the west end wall.
    rewards = [ts.reward for ts in run(env, [FORWARD] * 12)]
    touching = [env.task.last_events.wall]
    assert rewards[0] == 0.0  # 1.5 m from the wall: not touching yet.
    assert rewards[-1] == pytest.approx(-0.2) and touching[-1]
    rewards = [ts.reward for ts in run(env, [BACKWARD] * 6)]
    assert rewards[-1] == 0.0 and not env.task.last_events.wall
    env.close()


def test_agent_never_enters_a_wall_cell():
    env = make("random_goal_random_spawn_static_map", apple_prob=0.0)
    env.reset()
    maze = env.task.maze
    rng = np.random.default_rng(0)
    touches = 0
    for step in range(600):
        action = FORWARD if step % 25 else int(rng.integers(2, 4))
        ts = env.step(action)
        x, y = ts.observation["position"]
        assert not maze.is_wall(maze.cell_at(x, y)), f"agent inside a wall at step {step}: {(x, y)}"
        # The agent's sphere never sinks into a wall by more than a few millimetres.
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            r = GEOMETRY.agent_radius - 0.01
            assert not maze.is_wall(maze.cell_at(x + dx * r, y + dy * r))
        touches += env.task.last_events.wall
        if ts.last():
            env.reset()
    assert touches > 50  # It really was driven into walls.
    env.close()


def test_speeds_give_the_papers_time_scale():
    env = make(maze=CORRIDOR)
    env.reset()
    env.physics.place_agent(env.task.maze.cell_center(1, 1), 0.0)
    x0 = env.physics.agent_xy()[0]
    run(env, [FORWARD] * 12)
    steps_per_cell = 12 / (env.physics.agent_xy()[0] - x0)
    assert 4 <= steps_per_cell <= 8
    yaw0 = env.physics.agent_yaw()
    turned = []
    for _ in range(5):
        env.step(LEFT)
        turned.append(np.degrees(env.physics.agent_yaw() - yaw0))
    steps_for_90 = 1 + next(i for i, t in enumerate(turned) if t >= 85)
    assert 3 <= steps_for_90 <= 5
    env.close()


def test_depth_agrees_with_the_known_distance_to_a_wall():
    env = make(maze=DEAD_END, image_size=84, apple_prob=0.0)
    env.reset()
    env.physics.place_agent(env.task.maze.cell_center(1, 4), np.pi)  # x = 4.5, facing west.
    depth = env.task.get_observation(env.physics)["depth"]
    # Straight ahead the end wall is the face x = 1.0: 3.5 m along the optical axis.
    centre = depth[40:44, 40:44]
    assert centre == pytest.approx(3.5, abs=0.02)
    # Facing the north wall from the middle of the cell: its face is 0.5 m away.
    env.physics.place_agent(env.task.maze.cell_center(1, 3), np.pi / 2)
    depth = env.task.get_observation(env.physics)["depth"]
    assert depth[40:44, 40:44] == pytest.approx(0.5, abs=0.01)
    env.close()


def test_random_textures_change_per_episode_and_fixed_ones_do_not():
    def wall_materials(env, n):
        ids = env.task._maze_model.cell_geoms()
        out = []
        for _ in range(n):
            env.reset()
            out.append(env.physics.model.geom_matid[ids].copy().tobytes())
        return out

    env = make(random_textures=True)
    assert len(set(wall_materials(env, 3))) == 3
    fixed = make(random_textures=False)
    assert len(set(wall_materials(fixed, 3))) == 1
    env.close()
    fixed.close()


def test_random_map_stage_swaps_walls_into_place_and_names_the_map():
    env = make("random_goal_random_spawn_random_map", train_map_ids=[5, 6, 7, 8])
    model = env.physics.model
    ids = env.task._maze_model.cell_geoms()
    drawn = []
    for _ in range(6):
        env.reset()
        maze = env.task.maze
        raised = model.geom_pos[ids, 2] > 0
        expected = np.array([[ch == "*" for ch in row] for row in maze.rows])
        np.testing.assert_array_equal(raised, expected)
        assert env.task.map_set == "09x09-training" and env.task.map_id in (5, 6, 7, 8)
        assert maze is maps.load("09x09-training", env.task.map_id)
        drawn.append(env.task.map_id)
    assert len(set(drawn)) > 1
    env.close()


def test_map_set_and_id_of_static_and_hand_made_maps():
    env = make(map_set="09x09-testing", map_id=12)
    env.reset()
    assert (env.task.map_set, env.task.map_id) == ("09x09-testing", 12)
    assert env.task.maze is maps.load("09x09-testing", 12)
    env.close()
    env = make(maze=CORRIDOR)
    env.reset()
    assert (env.task.map_set, env.task.map_id) == (None, None)
    env.close()


def test_every_nine_by_nine_map_compiles_into_the_model():
    mm = mjcf.compile_model((9, 9), max_apples=12)
    regions = {ch: 0 for ch in "ABCDEFGHIJKLMNOPQRSTUVWXYZ"}
    ids = mm.cell_geoms()
    count = 0
    for map_set in ("09x09-training", "09x09-testing", "09x09-planning"):
        for map_id in maps.ids(map_set):
            maze = maps.load(map_set, map_id)
            mjcf.place_maze(mm, maze, {**regions, **{ch: 1 for ch in "abcdefghijklmnopqrstuvwxyz"}})
            assert (mm.model.geom_pos[ids, 2] > 0).sum() == len(maze.wall_cells)
            count += 1
    assert count == 1210


def test_planning_map_goal_cell_picks_a_branch():
    env = make(map_set="09x09-planning", map_id=4, goal_cell=(1, 7))
    ts = env.reset()
    maze = env.task.maze
    assert maze.goal_cells == ((1, 1), (1, 7))
    assert tuple(ts.observation["goal_position"]) == maze.cell_center(1, 7)
    default = make(map_set="09x09-planning", map_id=4)
    assert tuple(default.reset().observation["goal_position"]) == maze.cell_center(1, 1)
    env.close()
    default.close()


def test_mirowski_action_set_strafes():
    env = make(maze=CORRIDOR, action_set="mirowski8")
    assert env.action_spec().num_values == 8
    env.reset()
    env.physics.place_agent(env.task.maze.cell_center(1, 4), np.pi / 2)  # Facing north.
    x0 = env.physics.agent_xy()
    run(env, [3] * 3)  # strafe_right while facing north moves east.
    assert env.physics.agent_xy()[0] - x0[0] > 0.3
    env.close()


# ---- bad input: clear errors before MuJoCo is touched ----
@pytest.mark.parametrize("domain, task, message", [
    ("nav_mazes", STAGES[0], "unknown domain 'nav_mazes'"),
    ("nav_maze", "static_goal", "unknown task 'static_goal' in domain 'nav_maze'"),
])
def test_unknown_domain_or_task(domain, task, message):
    with pytest.raises(ValueError, match=message):
        suite.load(domain, task)


@pytest.mark.parametrize("kwargs, message", [
    ({"map_set": "10x10-training"}, "unknown map set '10x10-training'"),
    ({"map_id": 1001}, "map id 1001 is not in map set '09x09-training'"),
    ({"image_size": 0}, "image_size=0 is out of range; allowed 8..1024"),
    ({"image_size": 100000}, "image_size=100000 is out of range"),
    ({"image_size": 84.0}, "image_size must be an int"),
    ({"apple_prob": 1.5}, "apple_prob must be a number in \\[0, 1\\]"),
    ({"action_set": "wasd"}, "unknown action_set 'wasd'"),
    ({"maze": "*****\n*P*G*\n*****\n"}, "unreachable"),
    ({"goal_cell": (0, 0)}, "goal_cell=\\(0, 0\\) is not an open cell"),
    ({"colour": "red"}, "unknown task_kwargs \\['colour'\\]"),
    ({"train_map_ids": [1, 2]}, "train_map_ids applies to the random-map stage only"),
    ({"goal_cell": (1.7, 2.2)}, "goal_cell must be a \\(row, col\\) pair of ints, got \\(1.7, 2.2\\)"),
    ({"spawn_cell": (1, 1)}, "spawn_cell=\\(1, 1\\) is the goal cell"),
    ({"random_textures": "no"}, "random_textures must be True or False, got 'no'"),
    ({"random": "abc"}, "random must be None, a seed .* got 'abc'"),
    ({"random": -1}, "random must be None, a seed"),
    ({"apple_prob": np.float32(1.5)}, "apple_prob must be a number in \\[0, 1\\]"),
])
def test_bad_task_kwargs(kwargs, message):
    with pytest.raises(ValueError, match=message):
        suite.load("nav_maze", STAGES[0], kwargs)


def test_numpy_scalars_are_accepted():
    env = suite.load("nav_maze", STAGES[0], {"apple_prob": np.float32(0.5), "random": np.int64(3),
                                             "random_textures": np.bool_(False),
                                             "goal_cell": (np.int64(7), np.int64(7))})
    env.reset()
    assert env.task.goal_cell == (7, 7)
    env.close()


def test_a_closed_environment_says_so():
    env = make()
    env.reset()
    env.close()
    env.close()                                   # twice is fine
    for call in (env.reset, lambda: env.step(0)):
        with pytest.raises(RuntimeError, match="environment is closed"):
            call()


def test_bad_random_map_kwargs():
    with pytest.raises(ValueError, match="map id 0 is not in map set"):
        suite.load("nav_maze", STAGES[4], {"train_map_ids": [1, 0]})
    with pytest.raises(ValueError, match="train_map_ids must be a list of ints >= 0, got 5"):
        suite.load("nav_maze", STAGES[4], {"train_map_ids": 5})
    with pytest.raises(ValueError, match="goal_cell applies only to stages where it is static"):
        suite.load("nav_maze", STAGES[2], {"goal_cell": (1, 1)})


@pytest.mark.parametrize("action, message", [
    (4, "action 4 is out of range; allowed 0..3"),
    (-1, "action -1 is out of range"),
    (1.0, "action must be one integer"),
    ("forward", "action must be one integer"),
    (np.array([0, 1]), "action must be one integer"),
])
def test_invalid_actions_are_rejected(action, message):
    env = make()
    env.reset()
    with pytest.raises(ValueError, match=message):
        env.step(action)
    ts = env.step(np.int64(FORWARD))  # A numpy integer is fine.
    assert ts.step_type == dm_env.StepType.MID
    env.close()


GL_PROBE = ("import mjnav, os; from mjnav.world import maps; maps.load('09x09-training', 127); "
            "print(os.environ['MUJOCO_GL']); import mjnav.suite")


@pytest.mark.parametrize("value, env, message", [
    ("directx", {}, "MUJOCO_GL='directx' is not a rendering backend mjnav can use; set it to one "
                    "of egl, osmesa, glfw"),
    ("GLFW", {}, "MUJOCO_GL=glfw needs a display but DISPLAY is unset"),  # Normalised first.
    ("egl", {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent.json"},
     "OpenGL could not start with MUJOCO_GL='egl': Cannot initialize a headless EGL display. "
     "(apt-get install libegl1 libegl-mesa0"),
])
def test_an_unusable_gl_backend_is_named_in_one_line(value, env, message, tmp_path):
    import subprocess
    import sys

    base = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "MUJOCO_GL": value, **env}
    # Importing mjnav and reading maps needs no OpenGL; the first module that renders says why not.
    probe = subprocess.run([sys.executable, "-c", GL_PROBE], capture_output=True, text=True,
                           env=base)
    assert probe.returncode == 1 and probe.stdout.strip() == value.lower()
    assert message in probe.stderr.strip().splitlines()[-1]
    cli_run = subprocess.run([sys.executable, "-m", "mjnav", "eval", "--agent", "random", "--task",
                              "static_goal_static_spawn_static_map", "--maps", "127", "--out", str(tmp_path / "out")],
                             capture_output=True, text=True, env=base)
    assert cli_run.returncode == 1 and "Traceback" not in cli_run.stderr
    assert cli_run.stderr.startswith(f"mjnav: error: {message}")
    assert len(cli_run.stderr.strip().splitlines()) == 1
    assert mjnav.GL_BACKEND in ("egl", "osmesa", "glfw")


def test_a_backend_name_with_spaces_is_normalised_for_dm_control(tmp_path):
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", GL_PROBE + "; print('loaded')"],
                         capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "MUJOCO_GL": " EGL"})
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["egl", "loaded"]


def test_environments_sharing_one_gl_context_render_what_their_own_contexts_render():
    """Three maps stepped in lockstep on one SharedContext give the frames of three envs with
    their own contexts; the context is freed with the last environment."""
    from mjnav.world.render import SharedContext

    context = SharedContext()
    maps_ = (127, 169, 246)
    shared = [make(STAGES[3], map_id=m, random=i, gl_context=context) for i, m in enumerate(maps_)]
    own = [make(STAGES[3], map_id=m, random=i) for i, m in enumerate(maps_)]
    for a, b in zip(shared, own):
        a.reset()
        b.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        actions = rng.integers(4, size=len(maps_))
        for a, b, action in zip(shared, own, actions):
            x, y = a.step(np.int32(action)), b.step(np.int32(action))
            np.testing.assert_array_equal(x.observation["rgb"], y.observation["rgb"])
            np.testing.assert_array_equal(x.observation["depth"], y.observation["depth"])
    assert shared[0].task.render_top_down(shared[0].physics, 64).shape == (64, 64, 3)
    for env in shared[:-1] + own:
        env.close()
    assert context.gl is not None                 # still used by the last environment
    shared[-1].close()
    assert context.gl is None
    with pytest.raises(ValueError, match="gl_context must be a mjnav.world.render.SharedContext"):
        make(gl_context="egl")


# ---- dm_control conventions: environment_kwargs, the control rate, the model's statistic ----
def test_environment_kwargs_reach_control_environment_over_the_defaults():
    default = make()
    assert default.control_timestep() == pytest.approx(0.08) and default._n_sub_steps == 8
    default.close()
    env = suite.load("nav_maze", STAGES[0], {"image_size": 32},
                     environment_kwargs={"n_sub_steps": 4, "time_limit": 0.4})
    assert env.control_timestep() == pytest.approx(0.04)
    steps = [env.reset()] + [env.step(FORWARD) for _ in range(10)]
    assert [ts.last() for ts in steps].index(True) == 10   # 0.4 s of 0.04 s steps
    env.close()
    env = suite.load("nav_maze", STAGES[0], {"image_size": 16},
                     environment_kwargs={"flat_observation": True})
    spec = env.observation_spec()["observations"]
    spec.validate(env.reset().observation["observations"])
    assert spec.shape == (16 * 16 * 3 + 16 * 16 + 1 + 1 + 3 + 2 + 1 + 2,)
    env.close()


def test_control_timestep_scales_the_step_and_the_default_is_unchanged():
    moved = {}
    for control_timestep in (None, 0.08, 0.16):
        env = make(maze=CORRIDOR, apple_prob=0.0, control_timestep=control_timestep)
        env.reset()
        env.physics.place_agent(env.task.maze.cell_center(1, 1), 0.0)
        run(env, [FORWARD] * 8)
        moved[control_timestep] = env.physics.agent_xy()[0] - 1.5
        env.close()
    assert moved[None] == moved[0.08]                       # the default is 0.08 s, bit for bit
    assert moved[0.16] / moved[0.08] == pytest.approx(2.0, abs=0.1)


@pytest.mark.parametrize("task_kwargs, environment_kwargs, message", [
    ({"control_timestep": 0.025}, None, "control_timestep=0.025 s is not a whole number of 0.01 s"),
    ({"control_timestep": 0}, None, "control_timestep \\(seconds\\) must be a number in \\(0, 1\\]"),
    ({"control_timestep": "fast"}, None, "control_timestep \\(seconds\\) must be a number"),
    ({}, {"n_substeps": 4}, "unknown environment_kwargs .*\\['n_substeps'\\]; allowed: control_timestep, "
                             "flat_observation, legacy_step, n_sub_steps, time_limit"),
    ({"control_timestep": 0.04}, {"n_sub_steps": 4}, "the control rate is set twice"),
    ({}, ["n_sub_steps"], "environment_kwargs must be a dict"),
])
def test_bad_control_rate_and_environment_kwargs(task_kwargs, environment_kwargs, message):
    with pytest.raises(ValueError, match=message):
        suite.load("nav_maze", STAGES[0], task_kwargs, environment_kwargs=environment_kwargs)


@pytest.mark.parametrize("shape", [(9, 9), (7, 15)])
def test_statistic_frames_the_whole_maze_for_free_cameras(shape):
    rows, cols = shape
    model = mjcf.compile_model(shape, max_apples=0).model
    np.testing.assert_allclose(model.stat.center, (cols / 2, rows / 2, GEOMETRY.wall_height / 2))
    assert model.stat.extent == pytest.approx(np.sqrt(rows ** 2 + cols ** 2 + 1.0))
    # MuJoCo's default free camera looks at stat.center from 1.5 x stat.extent; at its 45 degree
    # field of view it then sees 1.24 x extent across, the maze's diagonal with room to spare.
    camera = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, camera)
    np.testing.assert_allclose(camera.lookat, model.stat.center)
    seen = 2 * camera.distance * np.tan(np.radians(model.vis.global_.fovy / 2))
    assert seen > np.hypot(rows, cols)
    # The clipping planes stay where they were in metres: 0.01 m near, far past the whole maze.
    assert model.vis.map.znear * model.stat.extent == pytest.approx(mjcf.NEAR_PLANE)
    assert model.vis.map.zfar * model.stat.extent == pytest.approx(2 * (rows + cols) + 11.0)


# ---- privileged layout and top-down observations ----
def test_layout_marks_agent_goal_and_uneaten_apples_at_their_cells():
    env = make(maze=CORRIDOR, apple_prob=1.0, privileged_observations=["layout", "top_down"],
               top_down_size=48)
    ts = env.reset()
    spec = env.observation_spec()
    for name in ("layout", "top_down"):
        spec[name].validate(ts.observation[name])
    F, W, G, A, P = (nav_maze.LAYOUT_FLOOR, nav_maze.LAYOUT_WALL, nav_maze.LAYOUT_GOAL,
                     nav_maze.LAYOUT_APPLE, nav_maze.LAYOUT_AGENT)
    # CORRIDOR's row 1 is "*P A A G*": the agent on P (1, 1), apples on (1, 3) and (1, 5), goal (1, 7).
    np.testing.assert_array_equal(ts.observation["layout"], [[W] * 9, [W, P, F, A, F, A, F, G, W], [W] * 9])
    env.physics.place_agent(env.task.maze.cell_center(1, 2), 0.0)   # facing east, one cell short
    for _ in range(20):
        ts = env.step(FORWARD)
        if env.task.maze.cell_at(*env.physics.agent_xy()) == (1, 4):
            break
    assert env.task.last_events.apples == 0 and len(env.task.apple_positions) == 1
    np.testing.assert_array_equal(ts.observation["layout"][1], [W, F, F, F, P, A, F, G, W])
    top = ts.observation["top_down"]
    assert top.shape == (48, 48, 3) and top.dtype == np.uint8 and top.std() > 10
    np.testing.assert_array_equal(top, env.task.render_top_down(env.physics, 48))
    env.close()


def test_privileged_observations_are_off_by_default():
    env = make()
    assert not {"layout", "top_down"} & set(env.observation_spec())
    assert not {"layout", "top_down"} & set(env.reset().observation)
    env.close()


@pytest.mark.parametrize("kwargs, message", [
    ({"privileged_observations": "layout"}, "privileged_observations must be a list of names"),
    ({"privileged_observations": ["map"]}, "unknown privileged_observations \\['map'\\]; allowed: layout, top_down"),
    ({"top_down_size": 32}, "top_down_size applies only with 'top_down'"),
    ({"privileged_observations": ["top_down"], "top_down_size": 4}, "top_down_size=4 is out of range"),
])
def test_bad_privileged_observation_kwargs(kwargs, message):
    with pytest.raises(ValueError, match=message):
        suite.load("nav_maze", STAGES[0], kwargs)


# ---- large hand-made mazes ----
def test_a_45x45_maze_draws_every_wall_apple_goal_and_the_agent():
    maze = generate(45, 0)
    env = make(maze=maze, image_size=16)
    env.reset()
    task = env.task
    frame = task.render_top_down(env.physics, 180)                 # 4 px per cell
    scene = task._renderer._scene
    drawn = {scene.geoms[i].objid for i in range(scene.ngeom)
             if scene.geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM}
    mm = task._maze_model
    walls = set(mm.cell_geoms()[maze.wall_mask].tolist())
    apples = set(mm.apple_geoms[:len(task.apple_positions)])
    others = {mujoco.mj_name2id(mm.model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("floor", "goal", "agent")}
    assert len(walls) == len(maze.wall_cells) == 923 and len(apples) > 200
    assert drawn == walls | apples | others
    assert scene.ngeom < scene.maxgeom
    # Every wall cell's centre pixel shows a wall, not the floor's colour.
    centres = frame[2::4, 2::4]
    floor_colour = np.median(centres[~maze.wall_mask], axis=0)
    assert not (centres[maze.wall_mask] == floor_colour).all(axis=-1).any()
    env.close()


def test_a_maze_wider_than_179_cells_builds_its_top_view():
    """MuJoCo's compiler refuses fovy >= 180 even for orthographic cameras ("fovy too large in
    camera 'top'"); a 3x181 corridor still gets its 181 m wide top view."""
    corridor = "*" * 181 + "\n*P" + " " * 177 + "G*\n" + "*" * 181 + "\n"
    env = make(maze=corridor, image_size=16, apple_prob=0.0)
    env.reset()
    mm = env.task._maze_model
    assert mm.model.cam_fovy[mm.top_camera] == 181
    frame = env.task.render_top_down(env.physics, 181)             # 1 px per cell: rows 89-91
    floor_colour = frame[90, 90]
    assert (frame[90, 1:180] == floor_colour).all(axis=-1).sum() >= 170   # the corridor, end to end
    for wall_row in (89, 91):
        assert frame[wall_row].any(axis=-1).all()                          # drawn across
        assert not (frame[wall_row] == floor_colour).all(axis=-1).any()    # as walls
    env.close()


def test_an_oversize_maze_gets_a_clear_error_before_mujoco():
    side = mjcf.MAX_MAZE_SIDE + 2
    corridor = "*" * side + "\n*P" + " " * (side - 4) + "G*\n" + "*" * side + "\n"
    with pytest.raises(ValueError, match=f"a 3x{side} maze is too large: mjnav compiles mazes of at most "
                                         f"{mjcf.MAX_MAZE_SIDE} cells a side"):
        make(maze=corridor)
    with pytest.raises(ValueError, match=f"a {side}x5 maze is too large"):
        mjcf.compile_model((side, 5), max_apples=0)


def test_copying_or_pickling_an_env_is_refused_cleanly(capfd):
    import copy
    import pickle

    env = make(map_id=127, image_size=16)
    for attempt in (copy.deepcopy, pickle.dumps):
        with pytest.raises(TypeError, match="owns an OpenGL context and cannot be copied or "
                                            "pickled.*mjnav.suite.load"):
            attempt(env)
    import gc
    gc.collect()
    assert "Traceback" not in capfd.readouterr().err  # No half-copied GL context left to free.
    assert env.reset().observation["rgb"].shape == (16, 16, 3)  # The original still works.
    env.close()
