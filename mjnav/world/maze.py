"""Text mazes: the one currency shared by the generator, the compiler, the tasks and the metrics.

A maze is a DeepMind Lab entity layer, one row per line, every row the same width:

* ``*`` wall, ``G`` goal candidate, ``P`` spawn candidate,
* ``A`` open floor that may hold an apple, and a space for plain open floor.

The variations layer has one letter per cell; cells that share a letter share a wall texture.
Cells are ``(row, col)`` with row 0 at the top of the text.  In the world, x grows with the column
and y grows towards row 0, so a top-down view looks like the text.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import string
import zlib
from typing import Iterator, Sequence

import numpy as np

from mjnav.world.geometry import GEOMETRY

Cell = tuple[int, int]

WALL = "*"
GOAL = "G"
SPAWN = "P"
APPLE = "A"
FLOOR = " "
ENTITY_CHARS = frozenset(WALL + GOAL + SPAWN + APPLE + FLOOR)
VARIATION_CHARS = frozenset(string.ascii_letters + string.digits + ".")

# Rules of the paper's generator (the map set's README).
EXTRA_OPENING_PROB = 0.15  # After the DFS every interior cell is opened with this probability.


class MazeError(ValueError):
    """A maze text that breaks the format's rules."""


def _rows(text: str) -> list[str]:
    """Splits maze text into rows, dropping one trailing newline and trailing empty lines."""
    rows = text.split("\n")
    while rows and rows[-1] == "":
        rows.pop()
    return rows


@dataclasses.dataclass(frozen=True)
class Maze:
    """An immutable text maze with its texture regions and grid geometry.

    Build one with :meth:`Maze.from_text` (which validates) or :func:`generate`.
    """

    entity: str
    variations: str

    @classmethod
    def from_text(cls, entity: str, variations: str | None = None) -> "Maze":
        """Parses and validates an entity layer (and optional variations layer).

        Raises :class:`MazeError` naming the problem for ragged rows, unknown characters, an open
        outer ring, no open cell, no goal or spawn, a goal unreachable from a spawn, or a
        variations layer of the wrong shape.  Without ``variations``, texture regions are derived
        deterministically from the entity text (Voronoi cells around random seeds, as the
        original generator did).
        """
        if not isinstance(entity, str):
            raise MazeError(f"maze entity must be a str, got {type(entity).__name__}")
        rows = _rows(entity)
        if not rows:
            raise MazeError("maze entity is empty; expected rows of '*', 'G', 'P', 'A' or ' '")
        width = len(rows[0])
        for r, row in enumerate(rows):
            if len(row) != width:
                raise MazeError(
                    f"ragged maze: row {r} has {len(row)} characters, row 0 has {width}; "
                    "every row must have the same width")
            bad = set(row) - ENTITY_CHARS
            if bad:
                raise MazeError(
                    f"unknown character(s) {sorted(bad)!r} in row {r} ({row!r}); allowed: "
                    "'*' wall, 'G' goal, 'P' spawn, 'A' apple floor, ' ' floor")
        height = len(rows)
        if height < 3 or width < 3:
            raise MazeError(f"maze is {height}x{width}; it needs at least 3x3 with a wall border")
        for r, row in enumerate(rows):
            for c, ch in enumerate(row):
                on_border = r in (0, height - 1) or c in (0, width - 1)
                if on_border and ch != WALL:
                    raise MazeError(
                        f"cell {(r, c)} on the outer ring is {ch!r}; the outer ring must be walls '*'")
        entity = "\n".join(rows) + "\n"
        if variations is None:
            variations = _derived_variations(entity, height, width)
        else:
            vrows = _rows(variations)
            if len(vrows) != height or any(len(v) != width for v in vrows):
                raise MazeError(
                    f"variations layer has shape {len(vrows)}x{len(vrows[0]) if vrows else 0}, "
                    f"the entity layer {height}x{width}; they must match")
            bad = set("".join(vrows)) - VARIATION_CHARS
            if bad:
                raise MazeError(f"unknown variation character(s) {sorted(bad)!r}; use letters or digits")
            variations = "\n".join(vrows) + "\n"
        maze = cls(entity=entity, variations=variations)
        maze._validate_connectivity()
        return maze

    # ---- the grid ----
    @functools.cached_property
    def rows(self) -> tuple[str, ...]:
        """The entity layer as a tuple of rows."""
        return tuple(_rows(self.entity))

    @functools.cached_property
    def variation_rows(self) -> tuple[str, ...]:
        """The variations layer as a tuple of rows."""
        return tuple(_rows(self.variations))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the grid."""
        return len(self.rows), len(self.rows[0])

    @functools.cached_property
    def wall_mask(self) -> np.ndarray:
        """A read-only (rows, cols) bool array, True on the wall cells."""
        mask = np.array([[ch == WALL for ch in row] for row in self.rows])
        mask.flags.writeable = False
        return mask

    def __getitem__(self, cell: Cell) -> str:
        r, c = cell
        return self.rows[r][c]

    def is_wall(self, cell: Cell) -> bool:
        """Whether ``cell`` is a wall; cells outside the grid count as walls."""
        r, c = cell
        h, w = self.shape
        return not (0 <= r < h and 0 <= c < w) or self.rows[r][c] == WALL

    def _cells_with(self, chars: str) -> tuple[Cell, ...]:
        return tuple((r, c) for r, row in enumerate(self.rows) for c, ch in enumerate(row) if ch in chars)

    @functools.cached_property
    def wall_cells(self) -> tuple[Cell, ...]:
        """Wall cells in reading order."""
        return self._cells_with(WALL)

    @functools.cached_property
    def open_cells(self) -> tuple[Cell, ...]:
        """Every non-wall cell in reading order."""
        return self._cells_with(GOAL + SPAWN + APPLE + FLOOR)

    @functools.cached_property
    def goal_cells(self) -> tuple[Cell, ...]:
        """The ``G`` cells in reading order (static-goal candidates)."""
        return self._cells_with(GOAL)

    @functools.cached_property
    def spawn_cells(self) -> tuple[Cell, ...]:
        """The ``P`` cells in reading order (static-spawn candidates)."""
        return self._cells_with(SPAWN)

    @functools.cached_property
    def apple_cells(self) -> tuple[Cell, ...]:
        """The ``A`` cells reachable from the spawn (apple candidates)."""
        return tuple(c for c in self._cells_with(APPLE) if c in self._reachable_set)

    @functools.cached_property
    def reachable_cells(self) -> tuple[Cell, ...]:
        """Open cells connected to the first spawn: where random goals and spawns are drawn."""
        return tuple(c for c in self.open_cells if c in self._reachable_set)

    @functools.cached_property
    def _reachable_set(self) -> frozenset[Cell]:
        dist = self.distances_from(self.spawn_cells[0])
        return frozenset(c for c in self.open_cells if dist[c] >= 0)

    def neighbours(self, cell: Cell) -> Iterator[Cell]:
        """The open 4-neighbours of ``cell``."""
        r, c = cell
        for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if not self.is_wall(nb):
                yield nb

    # ---- shortest paths ----
    @functools.lru_cache(maxsize=None)
    def distances_from(self, cell: Cell) -> np.ndarray:
        """BFS distances in cells from ``cell`` to every cell; -1 where unreachable or wall.

        The returned array is read-only and cached per source cell.
        """
        cell = self._checked_open(cell)
        dist = np.full(self.shape, -1, dtype=np.int32)
        dist[cell] = 0
        queue = collections.deque([cell])
        while queue:
            cur = queue.popleft()
            for nb in self.neighbours(cur):
                if dist[nb] < 0:
                    dist[nb] = dist[cur] + 1
                    queue.append(nb)
        dist.flags.writeable = False
        return dist

    def shortest_path_length(self, a: Cell, b: Cell) -> int:
        """Length of the shortest 4-connected path from ``a`` to ``b`` in cells (moves).

        Raises :class:`MazeError` if ``b`` cannot be reached from ``a``.
        """
        d = int(self.distances_from(tuple(a))[self._checked_open(b)])
        if d < 0:
            raise MazeError(f"cell {tuple(b)} is not reachable from {tuple(a)}")
        return d

    def shortest_path(self, a: Cell, b: Cell) -> list[Cell]:
        """One shortest path from ``a`` to ``b`` as a list of cells, both ends included."""
        a, b = tuple(a), tuple(b)
        self.shortest_path_length(a, b)  # Validates reachability.
        to_b = self.distances_from(b)
        path = [a]
        while path[-1] != b:
            here = path[-1]
            path.append(min(self.neighbours(here), key=lambda nb: (to_b[nb] < 0, to_b[nb])))
        return path

    def _checked_open(self, cell: Sequence[int]) -> Cell:
        cell = (int(cell[0]), int(cell[1]))
        if self.is_wall(cell):
            raise MazeError(f"cell {cell} is a wall or outside the {self.shape[0]}x{self.shape[1]} grid")
        return cell

    # ---- world coordinates ----
    def cell_center(self, row: int, col: int) -> tuple[float, float]:
        """World (x, y) in metres of the centre of cell (row, col)."""
        s = GEOMETRY.cell_size
        return (col + 0.5) * s, (self.shape[0] - row - 0.5) * s

    def cell_at(self, x: float, y: float) -> Cell:
        """The (row, col) cell containing world point (x, y)."""
        s = GEOMETRY.cell_size
        return self.shape[0] - 1 - int(np.floor(y / s)), int(np.floor(x / s))

    @property
    def extent(self) -> tuple[float, float]:
        """World size (x, y) of the whole grid in metres."""
        return self.shape[1] * GEOMETRY.cell_size, self.shape[0] * GEOMETRY.cell_size

    # ---- validation ----
    def _validate_connectivity(self) -> None:
        if not self.open_cells:
            raise MazeError("maze has no open cell; it needs at least a goal 'G' and a spawn 'P'")
        if not self.goal_cells:
            raise MazeError("maze has no goal cell 'G'")
        if not self.spawn_cells:
            raise MazeError("maze has no spawn cell 'P'")
        for p in self.spawn_cells:
            dist = self.distances_from(p)
            for g in self.goal_cells:
                if dist[g] < 0:
                    raise MazeError(f"goal {g} is unreachable from spawn {p}")

    def __str__(self) -> str:
        return self.entity


def _derived_variations(entity: str, height: int, width: int) -> str:
    """Texture regions for a maze without a variations layer: Voronoi cells around random seeds.

    The original generator used 8 seeds (4 for mazes of 5 rows or fewer); the seeds here come
    from a checksum of the entity text, so the same maze always gets the same regions.
    """
    rng = np.random.default_rng(zlib.crc32(entity.encode()))
    n_seeds = 4 if height <= 5 else 8
    seeds = np.stack([rng.integers(0, height, n_seeds), rng.integers(0, width, n_seeds)], axis=1)
    rr, cc = np.mgrid[0:height, 0:width]
    d2 = (rr[..., None] - seeds[:, 0]) ** 2 + (cc[..., None] - seeds[:, 1]) ** 2
    region = np.argmin(d2, axis=-1)
    return "".join("".join(string.ascii_uppercase[i] for i in row) + "\n" for row in region)


def generate(size: int, seed: int) -> Maze:
    """Generates a ``size`` x ``size`` maze by recursive-backtracker DFS, as the paper's maps were.

    Rules (from the released map set): cells sit at odd coordinates with walls between them; the
    goal ``G`` is the DFS start cell; afterwards every interior cell is opened with probability
    0.15, making loops and open areas; the first open cell in reading order becomes the spawn
    ``P``; every other open cell is an apple candidate ``A``; texture regions are Voronoi cells.
    The same ``seed`` gives the same maze.
    """
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)):
        raise MazeError(f"maze size must be an int, got {size!r}")
    if size < 5 or size % 2 == 0:
        raise MazeError(f"maze size must be odd and >= 5, got {size}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise MazeError(f"seed must be an int, got {seed!r}")
    rng = np.random.default_rng(seed)
    grid = np.full((size, size), WALL, dtype="<U1")
    odd = np.arange(1, size, 2)
    start = (int(rng.choice(odd)), int(rng.choice(odd)))
    grid[start] = FLOOR
    stack = [start]
    while stack:
        r, c = stack[-1]
        options = [(r + dr, c + dc) for dr, dc in ((-2, 0), (2, 0), (0, -2), (0, 2))
                   if 0 < r + dr < size - 1 and 0 < c + dc < size - 1 and grid[r + dr, c + dc] == WALL]
        if not options:
            stack.pop()
            continue
        nr, nc = options[rng.integers(len(options))]
        grid[(r + nr) // 2, (c + nc) // 2] = FLOOR
        grid[nr, nc] = FLOOR
        stack.append((nr, nc))
    opened = rng.random((size - 2, size - 2)) < EXTRA_OPENING_PROB
    grid[1:-1, 1:-1][opened] = FLOOR
    grid[grid == FLOOR] = APPLE
    grid[start] = GOAL
    spawn = next(cell for cell in zip(*np.nonzero(grid != WALL)) if tuple(cell) != start)
    grid[spawn] = SPAWN
    entity = "".join("".join(row) + "\n" for row in grid)
    return Maze.from_text(entity)
