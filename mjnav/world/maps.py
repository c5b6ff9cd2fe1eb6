"""The paper's map set (Dhiman et al. 2018), shipped under ``assets/maps`` (the package ``mjnav.assets``) (CC BY 4.0).

Map sets are named after their files: ``"09x09-training"`` (ids 1-1000), ``"09x09-testing"``
(ids 1-200), ``"09x09-planning"`` (ids 1-10), the other sizes ``"05x05-training"`` ..
``"15x15-testing"``, and ``"nav_maze"`` (DeepMind Lab's nav_maze levels).
"""

from __future__ import annotations

import functools
import json
from importlib import resources

from mjnav.world.maze import Maze

# The ten maps of the paper's static-map experiments (ids in 09x09-training).
PAPER_MAPS = (127, 169, 246, 336, 445, 589, 691, 828, 844, 956)
# The paper's planning maps (ids in 09x09-planning); a ``goal_cell`` puts the goal on a branch.
PLANNING_MAPS = {"square": 2, "goal": 6, "wrench": 4}

_MAP_DIR = resources.files("mjnav.assets") / "maps"
MAX_ID_RANGE = 100_000  # parse_ids refuses larger ranges before building them.


def map_sets() -> tuple[str, ...]:
    """Names of the shipped map sets."""
    return tuple(sorted(p.name.removesuffix(".jsonl") for p in _MAP_DIR.iterdir()
                        if p.name.endswith(".jsonl")))


@functools.lru_cache(maxsize=None)
def _records(map_set: str) -> dict[int, tuple[str, str | None]]:
    if not isinstance(map_set, str) or map_set not in map_sets():
        raise ValueError(f"unknown map set {map_set!r}; available: {', '.join(map_sets())}")
    records = {}
    with (_MAP_DIR / f"{map_set}.jsonl").open() as f:
        for line in f:
            rec = json.loads(line)
            records[int(rec["id"])] = (rec["entity"], rec.get("variations"))
    return records


def ids(map_set: str) -> list[int]:
    """The map ids of ``map_set`` in increasing order."""
    return sorted(_records(map_set))


def check_ids(map_set: str, map_ids) -> list[int]:
    """Returns ``map_ids`` as a list of ints, raising ValueError naming any id not in the set."""
    available = _records(map_set)
    out = []
    for map_id in map_ids:
        if isinstance(map_id, bool) or not isinstance(map_id, int) and not hasattr(map_id, "__index__"):
            raise ValueError(f"map id must be an int, got {map_id!r}")
        map_id = int(map_id)
        if map_id not in available:
            raise ValueError(f"map id {map_id} is not in map set {map_set!r} "
                             f"(ids {min(available)}-{max(available)})")
        out.append(map_id)
    return out


def shape(map_set: str, map_id: int) -> tuple[int, int]:
    """(rows, cols) of a map, read from its text without building the :class:`Maze`."""
    (map_id,) = check_ids(map_set, [map_id])
    rows = _records(map_set)[map_id][0].rstrip("\n").split("\n")
    return len(rows), len(rows[0])


@functools.lru_cache(maxsize=None)
def load(map_set: str, map_id: int) -> Maze:
    """Loads map ``map_id`` of ``map_set`` as a :class:`~mjnav.world.maze.Maze`."""
    (map_id,) = check_ids(map_set, [map_id])
    entity, variations = _records(map_set)[map_id]
    if variations is not None and len(variations.split()) != len(entity.split()):
        # The released nav_maze records carry a 9x9 placeholder layer: derive regions instead.
        variations = None
    return Maze.from_text(entity, variations)


def parse_ids(text: str) -> list[int]:
    """Parses map ids like ``"1-10,20"`` into ``[1, ..., 10, 20]`` (ranges inclusive).

    Duplicates are dropped (first occurrence kept); raises ValueError naming the bad part.
    """
    ids: dict[int, None] = {}
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"map id list {text!r} is empty; use e.g. '1-1000' or '1-10,20'")
    for part in text.split(","):
        part = part.strip()
        low, sep, high = part.partition("-")
        try:
            a = int(low)
            b = int(high) if sep else a
        except ValueError:
            raise ValueError(f"bad map id or range {part!r} in {text!r}; "
                             "use ids and inclusive ranges like '1-10,20'") from None
        if a < 0 or b < a:
            raise ValueError(f"bad map id range {part!r} in {text!r}; "
                             "a range is low-high with 0 <= low <= high")
        if b - a >= MAX_ID_RANGE:
            raise ValueError(f"map id range {part!r} holds {b - a + 1} ids; a range may hold at most "
                             f"{MAX_ID_RANGE} (the map sets hold 10 to 1000 maps)")
        ids.update(dict.fromkeys(range(a, b + 1)))
    return list(ids)
