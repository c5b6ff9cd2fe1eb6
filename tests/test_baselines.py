"""The classical baselines (oracle, wall follower, explorer) on real rendered episodes."""

import math

import numpy as np

from mjnav import metrics, suite
from mjnav.world.maze import Maze
from mjnav.agents import registry, steering
from mjnav.agents.explorer import ExplorerAgent, OccupancyGrid
from mjnav.agents.oracle import OracleAgent, open_grid
from mjnav.agents.wall_follower import WallFollowerAgent

STATIC = "static_goal_static_spawn_static_map"
RANDOM_GOAL = "random_goal_random_spawn_static_map"

# An L-shaped corridor: 5 moves from P (1, 1) to G (4, 3), east then south.
L_CORRIDOR = """\
*****
*P  *
*** *
*** *
***G*
*****
"""
# A dead-end corridor: the spawn is at the closed west end.
DEAD_END = """\
********
*P    G*
********
"""
# A loop-free maze: P sits in a dead end; on the way to G a side branch at (3, 5) leads up to
# another dead end at (1, 5).
TREE = """\
*******
*   * *
* * * *
*P*   *
***** *
*G    *
*******
"""
# A corridor with a one-cell pocket on its south side at column 3.
POCKET = """\
*******
*P   G*
*** ***
*******
"""


def make(stage=STATIC, **kwargs):
    kwargs.setdefault("random", 0)
    kwargs.setdefault("image_size", 84)
    return suite.load("nav_maze", stage, kwargs)


def run(env, agent, steps):
    """Runs ``agent`` for ``steps`` steps; returns (goal steps, step distances, respawns, walls)."""
    ts = env.reset()
    agent.reset()
    hits, distances, respawns, walls = [], [], [], 0
    for t in range(1, steps + 1):
        ts = env.step(agent.act(ts))
        events = env.task.last_events
        distances.append(events.distance)
        walls += events.wall
        if events.goal:
            hits.append(t)
            respawns.append(events.respawn_position)
        if ts.last():
            break
    return hits, distances, respawns, walls


def inefficiency(env, hits, distances, respawns):
    """Distance inefficiency of the post-discovery segments, with the exact grid geodesic."""
    segments = metrics.segment_path_lengths(distances, hits)
    shortest = [metrics.geodesic_distance(env.task.maze, respawns[i], env.task.goal_cell)
                for i in range(len(segments))]
    return metrics.distance_inefficiency(segments, shortest)


# ---- shared steering ----

def test_steer_to_turns_toward_the_target_side():
    here = (1.5, 1.5)
    assert steering.steer_to(here, 0.0, (3.5, 1.6)) == steering.FORWARD
    assert steering.steer_to(here, 0.0, (1.5, 3.5)) == steering.TURN_LEFT  # North of an east-facer.
    assert steering.steer_to(here, 0.0, (1.5, -0.5)) == steering.TURN_RIGHT
    assert steering.steer_to(here, math.pi, (0.5, 1.5)) == steering.FORWARD  # Across the wrap.


def test_segment_clear_refuses_to_cut_a_wall_corner():
    grid = open_grid(Maze.from_text(L_CORRIDOR))
    assert steering.segment_clear(grid, (1.5, 4.5), (3.5, 4.5))  # Along the top corridor.
    assert steering.segment_clear(grid, (3.5, 4.5), (3.5, 1.5))  # Down the east corridor.
    assert not steering.segment_clear(grid, (1.5, 4.5), (3.5, 1.5))  # Through the walls.
    assert not steering.segment_clear(grid, (2.5, 4.5), (3.5, 3.5))  # Clipping the inner corner.


def test_registry_builds_the_baselines():
    env = make(maze=DEAD_END, image_size=16)
    for name, cls in (("oracle", OracleAgent), ("wall_follower", WallFollowerAgent),
                      ("explorer", ExplorerAgent)):
        assert isinstance(registry.make_agent(name, env, seed=3), cls)
    env.close()


# ---- oracle ----

def test_oracle_walks_the_l_corridor_nearly_along_the_shortest_path():
    env = make(maze=L_CORRIDOR, image_size=16, episode_steps=200)
    hits, distances, respawns, walls = run(env, OracleAgent(env), 200)
    bfs = env.task.maze.shortest_path_length(env.task.maze.spawn_cells[0], env.task.goal_cell)
    assert bfs == 5
    # 5 cells of ~5.7 forward steps, plus turning on the spot (at most 180 + 90 degrees).
    assert hits and hits[0] <= 5 * 6 + 14
    assert sum(distances[:hits[0]]) <= 1.15 * bfs
    assert len(hits) >= 4
    assert 0.8 <= inefficiency(env, hits, distances, respawns) <= 1.15
    assert walls == 0
    env.close()


def test_oracle_collects_goals_on_map_127_with_low_inefficiency():
    env = make(map_id=127, image_size=16, episode_steps=400)
    hits, distances, respawns, walls = run(env, OracleAgent(env), 400)
    assert len(hits) >= 4
    assert inefficiency(env, hits, distances, respawns) <= 1.15
    env.close()


def test_the_baselines_drive_with_the_mirowski8_action_set():
    # mirowski8 puts strafing where paper4 has the turns: the baselines must use its indices.
    for agent_cls, steps in ((OracleAgent, 200), (WallFollowerAgent, 200), (ExplorerAgent, 200)):
        env = make(maze=L_CORRIDOR, image_size=16, episode_steps=steps, action_set="mirowski8")
        hits, _, _, _ = run(env, agent_cls(env), steps)
        assert len(hits) >= 2, agent_cls.__name__
        env.close()


# ---- wall follower ----

def test_wall_follower_turns_out_of_a_dead_end_to_the_goal():
    for seed in (0, 1):  # Two spawn headings.
        env = make(maze=DEAD_END, random=seed, episode_steps=100)
        hits, _, _, walls = run(env, WallFollowerAgent(env, seed), 100)
        assert hits and hits[0] <= 60, seed
        assert walls == 0
        env.close()


def _first_goal(env, agent, steps):
    """Steps until the first goal; returns (its step or None, the cells visited until then)."""
    ts = env.reset()
    agent.reset()
    maze = env.task.maze
    visited = []
    for t in range(1, steps + 1):
        ts = env.step(agent.act(ts))
        visited.append(maze.cell_at(*ts.observation["position"]))
        if env.task.last_events.goal:
            return t, visited
    return None, visited


def test_pure_left_hand_rule_explores_the_side_dead_end_and_escapes_it():
    env = make(maze=TREE, episode_steps=400)
    first_goal, visited = _first_goal(env, WallFollowerAgent(env, 0, switch_prob=0.0), 400)
    assert visited[30] != env.task.maze.spawn_cells[0]  # Out of the spawn's dead end early on.
    assert (1, 5) in visited  # Took the branch on its left into the other dead end ...
    assert first_goal is not None and first_goal <= 350  # ... and came back out to the goal.
    env.close()


def test_wall_follower_solves_a_loop_free_maze():
    env = make(maze=TREE, episode_steps=400)
    for seed in (0, 1):
        first_goal, _ = _first_goal(env, WallFollowerAgent(env, seed), 400)
        assert first_goal is not None and first_goal <= 350, seed
    env.close()


# ---- explorer ----

def _check_map(grid: OccupancyGrid, truth: np.ndarray):
    """Every cell the map knows agrees with the true maze (``truth``: world-aligned open cells)."""
    w, h = truth.shape
    occupied, free = grid.occupied()[:w, :h], grid.free()[:w, :h]
    assert not (occupied & truth).any(), np.argwhere(occupied & truth)
    assert not (free & ~truth).any(), np.argwhere(free & ~truth)
    assert not grid.free()[w:, :].any() and not grid.free()[:, h:].any()  # Nothing beyond the maze.
    return occupied, free


def test_explorer_maps_one_rendered_view():
    env = make(maze=POCKET)
    env.reset()
    truth = open_grid(env.task.maze)  # Rows 1 and 2 of the text are iy = 2 and 1.
    env.physics.place_agent((1.5, 2.5), 0.0)  # Centre of P, facing east down the corridor.
    depth = env.task.get_observation(env.physics)["depth"]
    grid = OccupancyGrid()
    grid.integrate((1.5, 2.5), 0.0, depth)
    occupied, free = _check_map(grid, truth)
    assert all(free[ix, 2] for ix in range(1, 6))  # The corridor, the goal's cell included.
    assert grid.wall_votes[5, 2] == 0  # The goal's floating sphere is not taken for a wall.
    assert free[3, 1]  # The pocket on the right-hand (south) side.
    assert occupied[6, 2]  # The corridor's east end.
    assert occupied[4, 3] and occupied[5, 3] and occupied[4, 1]  # Its north and south walls.
    assert not free[3, 3]  # A mirrored view would see the pocket on the north side.
    env.close()


def test_explorer_maps_a_small_maze_in_a_few_steps():
    env = make(maze=TREE, episode_steps=60)
    agent = ExplorerAgent(env)
    run(env, agent, 60)
    truth = open_grid(env.task.maze)
    occupied, free = _check_map(agent.grid, truth)
    assert free.sum() >= 8  # Most of the 15 open cells.
    assert occupied.sum() >= 10
    agent.reset()
    assert agent.grid.unknown().all() and agent.goal_cell is None


def test_explorer_returns_faster_once_it_knows_the_goal():
    env = make(RANDOM_GOAL, map_id=127, episode_steps=1200)
    agent = ExplorerAgent(env)
    hits, distances, respawns, _ = run(env, agent, 1200)
    assert len(hits) >= 5
    rows = env.task.maze.shape[0]
    goal_row, goal_col = env.task.goal_cell
    assert agent.goal_cell == (goal_col, rows - 1 - goal_row)  # Remembered the right cell.
    assert metrics.latency_ratio(hits) > 1.0
    assert inefficiency(env, hits, distances, respawns) <= 1.5
    env.close()
