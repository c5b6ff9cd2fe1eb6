"""Maze text, the shipped map set and the DFS generator."""

import numpy as np
import pytest

from mjnav.world import maps
from mjnav.world.maze import Maze, MazeError, generate

CORRIDOR = """\
*******
*P A G*
*******
"""

# Two routes from P to G: up the left (4 moves) or round the right (6 moves).
LOOP = """\
*******
*G    *
* *** *
*P    *
*******
"""


def test_corridor_cells_and_shortest_path():
    maze = Maze.from_text(CORRIDOR)
    assert maze.shape == (3, 7)
    assert maze.spawn_cells == ((1, 1),)
    assert maze.goal_cells == ((1, 5),)
    assert maze.apple_cells == ((1, 3),)
    assert maze.open_cells == ((1, 1), (1, 2), (1, 3), (1, 4), (1, 5))
    assert maze.shortest_path_length((1, 1), (1, 5)) == 4
    assert maze.shortest_path((1, 1), (1, 5)) == [(1, 1), (1, 2), (1, 3), (1, 4), (1, 5)]


def test_loop_maze_takes_the_short_branch():
    maze = Maze.from_text(LOOP)
    assert maze.shortest_path_length((3, 1), (1, 1)) == 2
    assert maze.shortest_path_length((3, 5), (1, 1)) == 6
    path = maze.shortest_path((3, 3), (1, 1))
    assert len(path) == 5 and path[0] == (3, 3) and path[-1] == (1, 1)
    assert all(maze.shortest_path_length(a, b) == 1 for a, b in zip(path, path[1:]))


def test_cell_world_mapping_round_trips():
    maze = Maze.from_text(LOOP)
    assert maze.cell_center(0, 0) == (0.5, 4.5)  # Row 0 is the top of the text: largest y.
    assert maze.cell_center(3, 1) == (1.5, 1.5)
    for cell in maze.open_cells:
        assert maze.cell_at(*maze.cell_center(*cell)) == cell
    assert maze.cell_at(1.01, 1.99) == (3, 1)
    assert maze.extent == (7.0, 5.0)


def test_isolated_open_cell_is_not_reachable():
    maze = Maze.from_text("*****\n*P*A*\n*G***\n*****\n")
    assert (1, 3) in maze.open_cells
    assert (1, 3) not in maze.reachable_cells
    assert maze.apple_cells == ()
    with pytest.raises(MazeError, match="not reachable"):
        maze.shortest_path_length((1, 1), (1, 3))


@pytest.mark.parametrize("text, message", [
    ("*****\n*P G*\n****\n", "ragged maze: row 2 has 4"),
    ("*****\n*PXG*\n*****\n", r"unknown character\(s\) \['X'\]"),
    ("*****\n*****\n*****\n", "no open cell"),
    ("*****\n*P*G*\n*****\n", r"goal \(1, 3\) is unreachable from spawn \(1, 1\)"),
    ("*****\n*P  *\n*****\n", "no goal"),
    ("*****\nP  G*\n*****\n", "outer ring"),
    ("", "empty"),
])
def test_malformed_maze_text_is_rejected_with_a_clear_message(text, message):
    with pytest.raises(MazeError, match=message):
        Maze.from_text(text)


def test_variations_layer_of_the_wrong_shape_is_rejected():
    with pytest.raises(MazeError, match="variations layer has shape 2x7"):
        Maze.from_text(CORRIDOR, "ABCDEFG\nABCDEFG\n")


def test_derived_variations_are_deterministic_and_cover_the_grid():
    a = Maze.from_text(LOOP)
    b = Maze.from_text(LOOP)
    assert a.variations == b.variations
    assert [len(r) for r in a.variation_rows] == [7] * 5
    assert 1 < len(set(a.variations) - {"\n"}) <= 8


def test_map_sets_and_ids():
    assert {"09x09-training", "09x09-testing", "09x09-planning", "05x05-training", "nav_maze"} <= set(maps.map_sets())
    assert maps.ids("09x09-training") == list(range(1, 1001))
    assert maps.ids("09x09-testing") == list(range(1, 201))
    assert len(maps.ids("09x09-planning")) == 10


def test_paper_map_127_matches_the_release():
    maze = maps.load("09x09-training", 127)
    assert maze.rows[1] == "*GAAAAAA*"
    assert maze.spawn_cells == ((4, 7),) and maze.goal_cells == ((1, 1),)
    assert maze.shortest_path_length((4, 7), (1, 1)) == 9


def test_every_nine_by_nine_map_parses():
    count = 0
    for map_set in ("09x09-training", "09x09-testing", "09x09-planning"):
        for map_id in maps.ids(map_set):
            maze = maps.load(map_set, map_id)
            assert maze.shape == (9, 9)
            assert maze.goal_cells[0] in maze.reachable_cells
            count += 1
    assert count == 1210


@pytest.mark.parametrize("map_set, map_id, message", [
    ("09x09-nope", 1, "unknown map set '09x09-nope'"),
    ("09x09-training", 0, "map id 0 is not in map set '09x09-training' \\(ids 1-1000\\)"),
    ("09x09-testing", 201, "map id 201 is not in map set"),
    ("09x09-training", "7", "map id must be an int"),
])
def test_bad_map_requests_name_the_bad_value(map_set, map_id, message):
    with pytest.raises(ValueError, match=message):
        maps.load(map_set, map_id)


def test_generator_is_seeded_and_follows_the_rules():
    maze = generate(9, seed=3)
    assert maze == generate(9, seed=3)
    assert maze != generate(9, seed=4)
    assert maze.shape == (9, 9)
    assert len(maze.goal_cells) == 1 and len(maze.spawn_cells) == 1
    # The goal is the DFS start: an odd cell; the spawn is the first open cell in reading order.
    goal = maze.goal_cells[0]
    assert goal[0] % 2 == 1 and goal[1] % 2 == 1
    first_open = next(c for c in maze.open_cells if c != goal)
    assert maze.spawn_cells[0] == first_open
    # Every odd cell was carved by the DFS, so all of them are reachable.
    odd = [(r, c) for r in range(1, 8, 2) for c in range(1, 8, 2)]
    assert set(odd) <= set(maze.reachable_cells)


def test_generator_opens_extra_cells_at_the_papers_rate():
    # A perfect DFS maze on n x n odd cells has exactly 2 * k - 1 open cells for k odd cells;
    # opening interior cells with p = 0.15 adds about 0.15 of the remaining walls.
    extra = []
    for seed in range(40):
        maze = generate(15, seed)
        k = 7 * 7
        interior_walls = 13 * 13 - (2 * k - 1)
        extra.append((len(maze.open_cells) - (2 * k - 1)) / interior_walls)
    assert 0.10 < np.mean(extra) < 0.20


@pytest.mark.parametrize("size", [4, 3, 8, 1])
def test_generator_rejects_even_or_small_sizes(size):
    with pytest.raises(MazeError, match=f"odd and >= 5, got {size}"):
        generate(size, seed=0)
