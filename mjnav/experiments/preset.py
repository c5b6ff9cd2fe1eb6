"""Presets: the TOML description of a study, parsed and checked into frozen dataclasses."""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable

from mjnav.checks import check_bool, check_choice, check_int, check_number
from mjnav.suite import TaskSpec, nav_maze
from mjnav.world import maps


LEARNER = "nav_a3c"
STAGES = tuple(nav_maze.STAGES)  # The paper's stages 1-5, in its order (section 4).
RANDOM_MAP_STAGE = STAGES[4]
PLANNING_STAGE = STAGES[0]  # Static goal (the branch's cell), static spawn, one planning map.
STUDIES = ("stages", "unseen", "planning", "attention")
SIDES = ("left", "right")

# Preset keys that only steer execution: changing them does not make another study.
EXECUTION_KEYS = ("name", "description", "max_retries")
# A3CConfig fields that the suite sets itself, so a preset's [train.a3c] may not.
OWN_A3C_FIELDS = ("task", "total_steps", "workers", "seed", "eval_episodes")


@dataclass(frozen=True)
class TrainSettings:
    """``[train]``: the A3C budget of every training trial."""

    steps: int                  # Agent steps per static-map model, summed over the workers.
    random_map_steps: int       # The same for the random-map models (studies 1-3).
    apple_prob: float           # Apples while training (the paper: 0.25).
    random_textures: bool       # Random wall textures while training (the paper: on).
    a3c: tuple = ()             # Further A3CConfig fields, as sorted (name, value) pairs.
    config: str = "mjnav"       # The named A3C config the fields apply over ("paper": Dhiman's).


@dataclass(frozen=True)
class EvalSettings:
    """``[eval]``: the evaluation of every trial."""

    episodes: int               # Episodes per map (the paper: 100).
    apple_prob: float           # Apples in studies 1 and 3 (study 2 sets its own).
    random_textures: bool       # Random textures in studies 1 and 3.


@dataclass(frozen=True)
class StagesStudy:
    """``[stages]``, study 1: each stage on each map; stage 5 trains on many maps."""

    stages: tuple[str, ...]
    map_set: str
    maps: tuple[int, ...]
    random_map_train_maps: int  # Stage 5 trains on the first this many maps of map_set.


@dataclass(frozen=True)
class UnseenStudy:
    """``[unseen]``, study 2: models trained on K maps, evaluated on held-out maps."""

    train_map_counts: tuple[int, ...]
    train_map_set: str
    test_map_set: str
    test_maps: tuple[int, ...]
    random_textures: tuple[bool, ...]
    apple_probs: tuple[float, ...]


@dataclass(frozen=True)
class PlanningMap:
    """One planning map and its goal cell (row, col) on either branch."""

    name: str
    map_id: int
    left: tuple[int, int]
    right: tuple[int, int]


@dataclass(frozen=True)
class PlanningStudy:
    """``[planning]``, study 3: the random-map model on two-branch maps."""

    train_maps: int             # The model trained on the first this many training maps.
    train_map_set: str
    map_set: str
    maps: tuple[PlanningMap, ...]


@dataclass(frozen=True)
class AttentionStrip:
    """One attention strip: a trained model (``train_stage`` on ``train_map``, or stage 5 on
    ``train_maps`` maps) run on ``map_id`` of ``map_set`` at ``stage``."""

    label: str
    train_stage: str
    train_map: int | None
    train_maps: int | None
    stage: str
    map_set: str
    map_id: int


@dataclass(frozen=True)
class AttentionStudy:
    """``[attention]``, study 4: which checkpoints and maps the strips use."""

    train_map_set: str
    strips: tuple[AttentionStrip, ...]


@dataclass(frozen=True)
class Preset:
    """A whole study, as read from a preset TOML file (see the shipped ``smoke.toml``)."""

    name: str
    description: str
    agent: str
    baselines: tuple[str, ...]
    seeds: tuple[int, ...]
    image_size: int
    episode_steps: int
    workers: int                # Hogwild workers of a training trial; eval workers of each trial.
    max_retries: int
    train: TrainSettings
    eval: EvalSettings
    stages: StagesStudy | None
    unseen: UnseenStudy | None
    planning: PlanningStudy | None
    attention: AttentionStudy | None
    source: str = dataclasses.field(default="", compare=False, repr=False)  # The TOML text.

    def study_dict(self) -> dict:
        """The preset as a JSON-able dict without the execution-only keys: what a results
        directory must agree with to be resumed."""
        d = json.loads(json.dumps(dataclasses.asdict(self)))
        for key in EXECUTION_KEYS + ("source",):
            d.pop(key, None)
        return d


_MISSING = object()


class _Table:
    """Reads one TOML table, with errors that name the key; :meth:`done` refuses unknown keys."""

    def __init__(self, table, where: str):
        if not isinstance(table, dict):
            raise ValueError(f"{where} must be a table, got {table!r}")
        self.table, self.where, self.used = table, where, set()

    def get(self, key: str, check: Callable, default=_MISSING):
        self.used.add(key)
        if key not in self.table:
            if default is _MISSING:
                raise ValueError(f"{self.where}: missing key {key!r}")
            return default
        name = f"{self.where}.{key}"
        try:
            return check(name, self.table[key])
        except (TypeError, ValueError) as exc:
            message = str(exc)
            raise ValueError(message if name in message else f"{name}: {message}") from None

    def sub(self, key: str, optional: bool = False):
        self.used.add(key)
        if key not in self.table:
            if optional:
                return None
            raise ValueError(f"{self.where}: missing table [{key}]")
        return _Table(self.table[key], f"{self.where}.{key}" if self.where != "preset" else key)

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise ValueError(f"{self.where}: unknown keys {unknown}; known: {sorted(self.used)}")


# Value checks of preset keys: each takes the key's dotted name and its TOML value.
def _int(low: int = 0, high: int | None = None):
    return lambda name, v: check_int(name, v, low, high)


def _prob(name: str, v) -> float:
    return check_number(name, v, 0.0, 1.0)


def _bool(name: str, v) -> bool:
    return check_bool(name, v)


def _str(name: str, v) -> str:
    if not isinstance(v, str):
        raise ValueError(f"{name} must be a string, got {v!r}")
    return v


def _list(item: Callable, allow_empty: bool = False):
    def check(name: str, v):
        if not isinstance(v, list) or (not v and not allow_empty):
            raise ValueError(f"{name} must be a {'' if allow_empty else 'non-empty '}list, got {v!r}")
        out = tuple(item(f"{name}[{i}]", x) for i, x in enumerate(v))
        if len(set(out)) != len(out):
            raise ValueError(f"{name} has duplicate entries: {v!r}")
        return out
    return check


def _map_set(name: str, v) -> str:
    return check_choice(f"map set for {name},", _str(name, v), maps.map_sets())


def _stage(name: str, v) -> str:
    """A stage as its number 1-5 or its name."""
    if isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= len(STAGES):
        return STAGES[v - 1]
    if isinstance(v, str) and v in STAGES:
        return v
    raise ValueError(f"{name} must be a stage 1-5 or one of {', '.join(STAGES)}; got {v!r}")


def _ids(name: str, v) -> tuple[int, ...]:
    """Map ids as a list of ints or a string like ``"1-100"`` / ``"1-10,20"``."""
    if isinstance(v, str):
        return tuple(maps.parse_ids(v))
    return _list(_int(0))(name, v)


def _cell(name: str, v) -> tuple[int, int]:
    if not isinstance(v, list) or len(v) != 2:
        raise ValueError(f"{name} must be a [row, col] cell, got {v!r}")
    return tuple(check_int(f"{name}[{i}]", x, 0) for i, x in enumerate(v))


def _tables(name: str, v) -> list:
    if not isinstance(v, list) or not v or not all(isinstance(x, dict) for x in v):
        raise ValueError(f"{name} must be one or more [[tables]], got {v!r}")
    return v


def frozen(v):
    """TOML values made hashable: lists become tuples, tables sorted pairs."""
    if isinstance(v, list):
        return tuple(frozen(x) for x in v)
    if isinstance(v, dict):
        return tuple(sorted((k, frozen(x)) for k, x in v.items()))
    return v


def thawed(v):
    """Inverse of :func:`frozen` for A3CConfig values (pairs become a dict only for ``net``)."""
    return [thawed(x) for x in v] if isinstance(v, tuple) else v


def first_ids(map_set: str, count: int, where: str) -> tuple[int, ...]:
    """The first ``count`` map ids of ``map_set``; ValueError naming ``where`` if it has fewer."""
    available = maps.ids(map_set)
    if count > len(available):
        raise ValueError(f"{where}: {count} maps asked for but {map_set!r} has {len(available)}")
    return tuple(available[:count])


def _parse_train(t: _Table, where: str) -> TrainSettings:
    steps = t.get("steps", _int(1))
    a3c_table = t.table.get("a3c", {})
    t.used.add("a3c")
    if not isinstance(a3c_table, dict):
        raise ValueError(f"{where}.a3c must be a table of A3CConfig fields")
    from mjnav.train import A3CConfig

    known = {f.name for f in dataclasses.fields(A3CConfig)}
    for key in a3c_table:
        if key in OWN_A3C_FIELDS:
            raise ValueError(f"{where}.a3c.{key}: set by the suite from the preset; "
                             "use the preset's own keys")
        if key not in known:
            raise ValueError(f"{where}.a3c.{key}: not an A3CConfig field; known: "
                             f"{', '.join(sorted(known - set(OWN_A3C_FIELDS)))}")
    settings = TrainSettings(
        steps=steps, random_map_steps=t.get("random_map_steps", _int(1), steps),
        apple_prob=t.get("apple_prob", _prob, TaskSpec.apple_prob),
        random_textures=t.get("random_textures", _bool, True),
        a3c=frozen(a3c_table), config=t.get("config", _named_config, "mjnav"))
    t.done()
    return settings


def _named_config(name: str, v) -> str:
    from mjnav.train import named_config

    named_config(_str(name, v))  # ValueError naming the allowed configs.
    return v


def _parse_stages(t: _Table) -> StagesStudy:
    map_set = t.get("map_set", _map_set, "09x09-training")
    study = StagesStudy(stages=t.get("stages", _list(_stage)), map_set=map_set,
                        maps=t.get("maps", _ids, maps.PAPER_MAPS),
                        random_map_train_maps=t.get("random_map_train_maps", _int(1), 1000))
    t.done()
    maps.check_ids(map_set, study.maps)
    first_ids(map_set, study.random_map_train_maps, "stages.random_map_train_maps")
    return study


def _parse_unseen(t: _Table) -> UnseenStudy:
    study = UnseenStudy(
        train_map_counts=t.get("train_map_counts", _list(_int(1))),
        train_map_set=t.get("train_map_set", _map_set, "09x09-training"),
        test_map_set=t.get("test_map_set", _map_set, "09x09-testing"),
        test_maps=t.get("test_maps", _ids, tuple(range(1, 101))),
        random_textures=t.get("random_textures", _list(_bool), (True, False)),
        apple_probs=t.get("apple_probs", _list(_prob), (0.0, 0.25)))
    t.done()
    for k in study.train_map_counts:
        first_ids(study.train_map_set, k, "unseen.train_map_counts")
    maps.check_ids(study.test_map_set, study.test_maps)
    return study


def _parse_planning(t: _Table) -> PlanningStudy:
    map_set = t.get("map_set", _map_set, "09x09-planning")
    train_map_set = t.get("train_map_set", _map_set, "09x09-training")
    train_maps = t.get("train_maps", _int(1), 1000)
    table = t.sub("maps")
    entries = []
    for name in table.table:
        m = table.sub(name)
        entry = PlanningMap(name=name, map_id=m.get("map_id", _int(0)),
                            left=m.get("left", _cell), right=m.get("right", _cell))
        m.done()
        maze = maps.load(map_set, maps.check_ids(map_set, [entry.map_id])[0])
        for side in SIDES:
            cell = getattr(entry, side)
            if cell not in maze.reachable_cells or cell == maze.spawn_cells[0]:
                raise ValueError(f"planning.maps.{name}.{side} = {list(cell)} is not a reachable "
                                 f"cell other than the spawn {maze.spawn_cells[0]} of map "
                                 f"{entry.map_id} of {map_set}")
        entries.append(entry)
    table.done()
    if not entries:
        raise ValueError("planning.maps: give at least one map")
    t.done()
    first_ids(train_map_set, train_maps, "planning.train_maps")
    return PlanningStudy(train_maps=train_maps, train_map_set=train_map_set, map_set=map_set,
                         maps=tuple(entries))


def _parse_attention(t: _Table) -> AttentionStudy:
    train_map_set = t.get("train_map_set", _map_set, "09x09-training")
    raw = t.get("strips", _tables)
    strips = []
    for i, item in enumerate(raw):
        s = _Table(item, f"attention.strips[{i}]")
        train_stage = s.get("train_stage", _stage)
        random_map = train_stage == RANDOM_MAP_STAGE
        strip = AttentionStrip(
            label=s.get("label", _str), train_stage=train_stage,
            train_map=None if random_map else s.get("train_map", _int(0)),
            train_maps=s.get("train_maps", _int(1)) if random_map else None,
            stage=s.get("stage", _stage), map_set=s.get("map_set", _map_set, train_map_set),
            map_id=s.get("map_id", _int(0)))
        s.done()
        maps.check_ids(strip.map_set, [strip.map_id])
        if strip.train_map is not None:
            maps.check_ids(train_map_set, [strip.train_map])
        else:
            first_ids(train_map_set, strip.train_maps, f"attention.strips[{i}].train_maps")
        strips.append(strip)
    if len({s.label for s in strips}) != len(strips):
        raise ValueError("attention.strips: labels must differ")
    t.done()
    return AttentionStudy(train_map_set=train_map_set, strips=tuple(strips))


def parse_preset(text: str, name: str = "<preset>") -> Preset:
    """The :class:`Preset` of a TOML text; ValueError naming the bad key otherwise."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"preset {name} is not valid TOML: {exc}") from None
    t = _Table(data, "preset")
    agent = t.get("agent", _str)
    train = _parse_train(t.sub("train"), "train")
    ev = t.sub("eval")
    eval_settings = EvalSettings(episodes=ev.get("episodes", _int(1)),
                                 apple_prob=ev.get("apple_prob", _prob, 0.0),
                                 random_textures=ev.get("random_textures", _bool, True))
    ev.done()
    studies = {}
    for key, parse in (("stages", _parse_stages), ("unseen", _parse_unseen),
                       ("planning", _parse_planning), ("attention", _parse_attention)):
        table = t.sub(key, optional=True)  # A study is on when its table is there ...
        enabled = table is not None and table.get("enabled", _bool, True)  # ... and not disabled.
        studies[key] = parse(table) if enabled else None
    preset = Preset(
        name=t.get("name", _str, Path(name).stem), description=t.get("description", _str, ""),
        agent=agent, baselines=t.get("baselines", _list(_str, allow_empty=True), ()),
        seeds=t.get("seeds", _list(_int(0)), (0,)),
        image_size=t.get("image_size", _int(nav_maze.MIN_IMAGE_SIZE, nav_maze.MAX_IMAGE_SIZE),
                         TaskSpec.image_size),
        episode_steps=t.get("episode_steps", _int(1), TaskSpec.episode_steps),
        workers=t.get("workers", _int(1), 1), max_retries=t.get("max_retries", _int(0), 1),
        train=train, eval=eval_settings, source=text, **studies)
    t.done()
    if not any(studies.values()):
        raise ValueError(f"preset {name}: no study enabled; give [stages], [unseen], [planning] "
                         "or [attention]")
    return preset


def shipped_presets() -> tuple[str, ...]:
    """Names of the presets that ship in ``assets/presets``."""
    folder = resources.files("mjnav.assets") / "presets"
    return tuple(sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                        if p.name.endswith(".toml")))


def load_preset(name_or_path) -> Preset:
    """A shipped preset by name (``"smoke"``, ``"paper"``) or a preset TOML file by path."""
    text_arg = os.fspath(name_or_path)
    if text_arg in shipped_presets():
        path = resources.files("mjnav.assets") / "presets" / f"{text_arg}.toml"
        return parse_preset(path.read_text(encoding="utf-8"), name=text_arg)
    path = Path(text_arg)
    if not path.is_file():
        raise ValueError(f"no preset {text_arg!r}: not a shipped preset "
                         f"({', '.join(shipped_presets())}) nor a file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"preset {path} is not UTF-8 text (byte {exc.start}: "
                         f"{exc.object[exc.start:exc.start + 1]!r}); save it as UTF-8") from None
    return parse_preset(text, name=str(path))
