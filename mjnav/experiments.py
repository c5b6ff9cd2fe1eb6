"""The paper's whole study as one grid of trials: presets, grid expansion, execution, results.

    from mjnav import backends, experiments
    report = experiments.run_suite("smoke", "results/smoke", backends.LocalBackend())  # or a TOML path
    print(experiments.format_report(report.rows))

or ``mjnav suite --preset smoke --out results/smoke [--backend ray]``.

1. **Preset** (:func:`load_preset`): a TOML file naming the agent (the learner ``"nav_a3c"`` or a
   baseline), the baselines, the seeds, the budgets and the four studies of Dhiman et al. 2018:

   * ``[stages]`` study 1: the five stages.  Stages 1-4 train one model per map and stage and
     evaluate it there; stage 5 trains one model on the first ``random_map_train_maps`` maps
     and evaluates it on each of ``maps`` (the paper's ten).
   * ``[unseen]`` study 2: one random-map model per ``train_map_counts`` K (the first K maps of
     ``train_map_set``), each evaluated on ``test_maps`` of ``test_map_set`` with random
     textures on/off x apples at each of ``apple_probs``.
   * ``[planning]`` study 3: the random-map model trained on ``train_maps`` maps, evaluated on
     the Square, Goal and Wrench maps with the goal put on the left or the right branch.
   * ``[attention]`` study 4: which trained model draws attention strips on which map; the strips
     themselves are :mod:`mjnav.attention`'s job, this module records the checkpoints in
     ``attention.json``.

   The shipped presets live in ``mjnav/presets`` (``smoke``: minutes on 2 cores; ``paper``: the
   paper's budgets); copy one and edit it.

2. **Grid** (:func:`expand`): a list of :class:`Trial`.  A trial is an optional
   :class:`TrainSpec` (one A3C run) and the :class:`EvalSpec` s run with its model.  Trials with
   equal TrainSpecs are merged, so the model trained on 1000 maps serves study 1's stage 5,
   study 2's K=1000 and study 3 at once.  Every baseline (and a baseline ``agent``) gets one
   eval-only trial per distinct evaluation of the grid.  Trial ids are a readable slug plus a
   short hash of the trial's spec (``nav_a3c-stage1-map127-seed0-1a2b3c4d``).

3. **Execution** (:func:`run_trial`): train with :func:`mjnav.train.train` into
   ``ROOT/trials/ID/train`` (resumed from its checkpoint after an interruption), then
   :func:`mjnav.evaluate.evaluate` each EvalSpec into ``ROOT/trials/ID/eval/LABEL`` (resumable
   too), with a :class:`~mjnav.agents.nav_a3c_agent.NavA3CAgent` on the checkpoint or the
   baseline's registry name.  A trial's output (training and evaluation progress) goes to
   ``ROOT/trials/ID/log.txt``.

4. **Results** (:func:`run_suite`), in ``ROOT``:

   * ``preset.toml``: the preset's text.  A rerun with the same preset resumes: finished trials
     are skipped, failed and unfinished ones run again.  Another preset is refused.
   * ``trials/ID/result.json`` (atomic): status ``done`` or ``failed``, the error with its
     traceback, attempts so far, elapsed seconds, the rows, the checkpoint (relative to ROOT).
     A failed trial is run again up to ``max_retries`` times per invocation.
   * ``summary.csv``: every finished trial's rows (:data:`ROW_COLUMNS`: the study tags, then
     :data:`mjnav.evaluate.SUMMARY_COLUMNS`), rewritten after each trial.
   * ``attention.json``: study 4's strips with the checkpoint each one uses.
   * ``suite.log``: a line per trial start and finish, as printed.

   Where the trials run is a backend's business (:mod:`mjnav.backends`): spawn processes on this
   machine, or Ray tasks on a cluster; only this process writes the files above.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import json
import math
import os
import re
import shutil
import sys
import time
import tomllib
import traceback
from collections import deque
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable, Sequence

from mjnav.files import DirectoryLock, atomic_write_text
from mjnav import evaluate as evaluation
from mjnav import maps
from mjnav.processes import sigterm_as_interrupt

LEARNER = "nav_a3c"
STAGES = ("static_goal_static_spawn_static_map", "static_goal_random_spawn_static_map",
          "random_goal_static_spawn_static_map", "random_goal_random_spawn_static_map",
          "random_goal_random_spawn_random_map")  # The paper's stages 1-5, in its order.
RANDOM_MAP_STAGE = STAGES[4]
PLANNING_STAGE = STAGES[0]  # Static goal (the branch's cell), static spawn, one planning map.
STUDIES = ("stages", "unseen", "planning", "attention")
SIDES = ("left", "right")

PRESET_FILE, SUMMARY_FILE, ATTENTION_FILE, LOG_FILE = (
    "preset.toml", "summary.csv", "attention.json", "suite.log")
TRIALS_DIR, RESULT_FILE, TRIAL_LOG = "trials", "result.json", "log.txt"

# Preset keys that only steer execution: changing them does not make another study.
EXECUTION_KEYS = ("name", "description", "max_retries")
# A3CConfig fields that the suite sets itself, so a preset's [train.a3c] may not.
OWN_A3C_FIELDS = ("task", "map_set", "map_id", "train_map_ids", "apple_prob", "image_size",
                  "task_kwargs", "total_steps", "workers", "seed", "eval_episodes")

ROW_TAGS = ("study", "trial_id", "eval_label", "agent", "seed", "stage", "train_maps",
            "train_steps", "random_textures", "apple_prob", "planning_map", "planning_side",
            "goal_cell")
ROW_COLUMNS = ROW_TAGS + tuple(c for c in evaluation.SUMMARY_COLUMNS if c != "agent")


# ----------------------------------------------------------------------------------------------
# 1. Presets
# ----------------------------------------------------------------------------------------------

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
        try:
            return check(self.table[key])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.where}.{key}: {exc}") from None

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


def _int(low: int = 0, high: int | None = None):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, int) or v < low or (high is not None and v > high):
            bound = f">= {low}" if high is None else f"in {low}..{high}"
            raise ValueError(f"expected an int {bound}, got {v!r}")
        return int(v)
    return check


def _prob(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
        raise ValueError(f"expected a number in [0, 1], got {v!r}")
    return float(v)


def _bool(v) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"expected true or false, got {v!r}")
    return v


def _str(v) -> str:
    if not isinstance(v, str):
        raise ValueError(f"expected a string, got {v!r}")
    return v


def _list(item: Callable, allow_empty: bool = False):
    def check(v):
        if not isinstance(v, list) or (not v and not allow_empty):
            raise ValueError(f"expected a {'' if allow_empty else 'non-empty '}list, got {v!r}")
        out = tuple(item(x) for x in v)
        if len(set(out)) != len(out):
            raise ValueError(f"duplicate entries in {v!r}")
        return out
    return check


def _map_set(v) -> str:
    v = _str(v)
    if v not in maps.map_sets():
        raise ValueError(f"unknown map set {v!r}; available: {', '.join(maps.map_sets())}")
    return v


def _stage(v) -> str:
    """A stage as its number 1-5 or its name."""
    if isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= len(STAGES):
        return STAGES[v - 1]
    if isinstance(v, str) and v in STAGES:
        return v
    raise ValueError(f"expected a stage 1-5 or one of {', '.join(STAGES)}; got {v!r}")


def _ids(v) -> tuple[int, ...]:
    """Map ids as a list of ints or a string like ``"1-100"`` / ``"1-10,20"``."""
    if isinstance(v, str):
        return tuple(maps.parse_ids(v))
    return _list(_int(0))(v)


def _cell(v) -> tuple[int, int]:
    if not isinstance(v, list) or len(v) != 2:
        raise ValueError(f"expected a [row, col] cell, got {v!r}")
    return tuple(_int(0)(x) for x in v)


def _tables(v) -> list:
    if not isinstance(v, list) or not v or not all(isinstance(x, dict) for x in v):
        raise ValueError(f"expected one or more [[tables]], got {v!r}")
    return v


def _frozen(v):
    """TOML values made hashable: lists become tuples, tables sorted pairs."""
    if isinstance(v, list):
        return tuple(_frozen(x) for x in v)
    if isinstance(v, dict):
        return tuple(sorted((k, _frozen(x)) for k, x in v.items()))
    return v


def _thawed(v):
    """Inverse of :func:`_frozen` for A3CConfig values (pairs become a dict only for ``net``)."""
    return [_thawed(x) for x in v] if isinstance(v, tuple) else v


def _first_ids(map_set: str, count: int, where: str) -> tuple[int, ...]:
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
        apple_prob=t.get("apple_prob", _prob, 0.25),
        random_textures=t.get("random_textures", _bool, True),
        a3c=_frozen(a3c_table), config=t.get("config", _named_config, "mjnav"))
    t.done()
    return settings


def _named_config(v) -> str:
    from mjnav.train import named_config

    named_config(_str(v))  # ValueError naming the allowed configs.
    return v


def _parse_stages(t: _Table) -> StagesStudy:
    map_set = t.get("map_set", _map_set, "09x09-training")
    study = StagesStudy(stages=t.get("stages", _list(_stage)), map_set=map_set,
                        maps=t.get("maps", _ids, maps.PAPER_MAPS),
                        random_map_train_maps=t.get("random_map_train_maps", _int(1), 1000))
    t.done()
    maps.check_ids(map_set, study.maps)
    _first_ids(map_set, study.random_map_train_maps, "stages.random_map_train_maps")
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
        _first_ids(study.train_map_set, k, "unseen.train_map_counts")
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
    _first_ids(train_map_set, train_maps, "planning.train_maps")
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
            _first_ids(train_map_set, strip.train_maps, f"attention.strips[{i}].train_maps")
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
        image_size=t.get("image_size", _int(8, 1024), 84),
        episode_steps=t.get("episode_steps", _int(1), 1200),
        workers=t.get("workers", _int(1), 1), max_retries=t.get("max_retries", _int(0), 1),
        train=train, eval=eval_settings, source=text, **studies)
    t.done()
    if not any(studies.values()):
        raise ValueError(f"preset {name}: no study enabled; give [stages], [unseen], [planning] "
                         "or [attention]")
    return preset


def shipped_presets() -> tuple[str, ...]:
    """Names of the presets that ship in ``mjnav/presets``."""
    folder = resources.files("mjnav") / "presets"
    return tuple(sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                        if p.name.endswith(".toml")))


def load_preset(name_or_path) -> Preset:
    """A shipped preset by name (``"smoke"``, ``"paper"``) or a preset TOML file by path."""
    text_arg = os.fspath(name_or_path)
    if text_arg in shipped_presets():
        path = resources.files("mjnav") / "presets" / f"{text_arg}.toml"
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


# ----------------------------------------------------------------------------------------------
# 2. The grid
# ----------------------------------------------------------------------------------------------

def stage_number(stage: str) -> int:
    """1-5: the paper's number of a stage name."""
    return STAGES.index(stage) + 1


def _pairs(d: dict) -> tuple:
    return tuple(sorted((k, _frozen(v)) for k, v in d.items()))


@dataclass(frozen=True)
class TrainSpec:
    """One A3C run: its stage and maps (one map for stages 1-4, the pool for stage 5)."""

    stage: str
    map_set: str
    map_ids: tuple[int, ...]
    steps: int
    seed: int
    workers: int
    image_size: int
    episode_steps: int
    apple_prob: float
    random_textures: bool
    a3c: tuple = ()             # Further A3CConfig fields, as sorted (name, value) pairs.
    config: str = "mjnav"       # The named A3C config under those fields.

    def a3c_config(self):
        """The :class:`~mjnav.train.A3CConfig` of this run (validates it)."""
        from mjnav.train import A3CConfig, named_config

        d = named_config(self.config)
        d |= {"task": self.stage, "map_set": self.map_set, "apple_prob": self.apple_prob,
              "image_size": self.image_size, "total_steps": self.steps, "workers": self.workers,
              "seed": self.seed, "eval_episodes": 0,
              "task_kwargs": {"episode_steps": self.episode_steps,
                              "random_textures": self.random_textures}}
        if self.stage == RANDOM_MAP_STAGE:
            d["train_map_ids"] = list(self.map_ids)
        else:
            d["map_id"] = self.map_ids[0]
        for key, value in self.a3c:
            if key == "net" and isinstance(value, tuple):
                d["net"] = {**d.get("net", {}), **dict(value)}
            else:
                d[key] = _thawed(value)
        return A3CConfig.from_dict(d)


@dataclass(frozen=True)
class EvalSpec:
    """One call of :func:`mjnav.evaluate.evaluate`, with the tags its rows carry."""

    label: str                  # Unique within a trial; the folder name under eval/.
    study: str
    stage: str
    map_set: str
    map_ids: tuple[int, ...]
    episodes: int
    task_kwargs: tuple          # Sorted (name, value) pairs.
    planning_map: str | None = None
    planning_side: str | None = None

    def kwargs(self) -> dict:
        """``task_kwargs`` as the dict that evaluate() takes."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.task_kwargs}


@dataclass(frozen=True)
class AttentionSpec:
    """An attention strip to draw with a trial's checkpoint (see :mod:`mjnav.attention`)."""

    label: str
    stage: str
    map_set: str
    map_id: int


@dataclass(frozen=True)
class Trial:
    """The unit of work: train (optional), then run each evaluation; one result.json."""

    agent: str
    seed: int
    workers: int
    train: TrainSpec | None
    evals: tuple[EvalSpec, ...]
    attention: tuple[AttentionSpec, ...] = ()

    @property
    def studies(self) -> tuple[str, ...]:
        """The studies this trial serves."""
        found = {e.study for e in self.evals} | ({"attention"} if self.attention else set())
        return tuple(s for s in STUDIES if s in found)

    @property
    def cpus(self) -> int:
        """CPUs the trial keeps busy: a training trial its Hogwild workers plus its own process;
        an eval-only trial its evaluation workers (with one, it evaluates in its own process;
        with more, its own process only waits for theirs)."""
        return self.workers + 1 if self.train is not None else self.workers

    def spec(self) -> dict:
        """The trial as a JSON-able dict (what its id hashes)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @functools.cached_property
    def id(self) -> str:
        """A readable slug plus 8 hex digits of the spec's SHA-1: stable across runs."""
        digest = hashlib.sha1(json.dumps(self.spec(), sort_keys=True).encode()).hexdigest()[:8]
        if self.train is not None:
            n = stage_number(self.train.stage)
            where = (f"train{len(self.train.map_ids)}" if self.train.stage == RANDOM_MAP_STAGE
                     else f"map{self.train.map_ids[0]}")
            slug = f"{self.agent}-stage{n}-{where}"
        else:
            slug = f"{self.agent}-{self.evals[0].label}" + (
                f"-and{len(self.evals) - 1}" if len(self.evals) > 1 else "")
        slug = re.sub(r"[^a-z0-9._-]+", "_", f"{slug}-seed{self.seed}".lower())
        return f"{slug}-{digest}"


def _eval_kwargs(preset: Preset, apple_prob: float, random_textures: bool, **more) -> tuple:
    return _pairs({"image_size": preset.image_size, "episode_steps": preset.episode_steps,
                   "apple_prob": apple_prob, "random_textures": random_textures, **more})


def _tex(on: bool) -> str:
    return "on" if on else "off"


def _learner_grid(preset: Preset, seed: int) -> dict[TrainSpec, dict]:
    """TrainSpec -> {"evals": {label: EvalSpec}, "attention": {label: AttentionSpec}}, in the
    order the specs first appear; equal specs from different studies land in one entry."""
    grid: dict[TrainSpec, dict] = {}
    ev = preset.eval
    base_kwargs = _eval_kwargs(preset, ev.apple_prob, ev.random_textures)

    def model(stage: str, map_set: str, map_ids: tuple[int, ...]) -> dict:
        steps = preset.train.random_map_steps if stage == RANDOM_MAP_STAGE else preset.train.steps
        spec = TrainSpec(stage=stage, map_set=map_set, map_ids=tuple(map_ids), steps=steps,
                         seed=seed, workers=preset.workers, image_size=preset.image_size,
                         episode_steps=preset.episode_steps, apple_prob=preset.train.apple_prob,
                         random_textures=preset.train.random_textures, a3c=preset.train.a3c,
                         config=preset.train.config)
        return grid.setdefault(spec, {"evals": {}, "attention": {}})

    def add(entry: dict, spec: EvalSpec) -> None:
        old = entry["evals"].setdefault(spec.label, spec)
        if old != spec:
            raise ValueError(f"two different evaluations are both labelled {spec.label!r}")

    s = preset.stages
    if s is not None:
        for stage in s.stages:
            if stage == RANDOM_MAP_STAGE:
                entry = model(stage, s.map_set, _first_ids(s.map_set, s.random_map_train_maps, ""))
                add(entry, EvalSpec("stages-stage5", "stages", stage, s.map_set, s.maps,
                                    ev.episodes, base_kwargs))
                continue
            for m in s.maps:
                add(model(stage, s.map_set, (m,)),
                    EvalSpec(f"stages-stage{stage_number(stage)}-map{m}", "stages", stage,
                             s.map_set, (m,), ev.episodes, base_kwargs))
    u = preset.unseen
    if u is not None:
        for k in u.train_map_counts:
            entry = model(RANDOM_MAP_STAGE, u.train_map_set, _first_ids(u.train_map_set, k, ""))
            for tex in u.random_textures:
                for apples in u.apple_probs:
                    add(entry, EvalSpec(f"unseen-textures_{_tex(tex)}-apples_{apples:g}", "unseen",
                                        RANDOM_MAP_STAGE, u.test_map_set, u.test_maps,
                                        ev.episodes, _eval_kwargs(preset, apples, tex)))
    p = preset.planning
    if p is not None:
        entry = model(RANDOM_MAP_STAGE, p.train_map_set,
                      _first_ids(p.train_map_set, p.train_maps, ""))
        for pm in p.maps:
            for side in SIDES:
                cell = getattr(pm, side)
                add(entry, EvalSpec(f"planning-{pm.name}-{side}", "planning", PLANNING_STAGE,
                                    p.map_set, (pm.map_id,), ev.episodes,
                                    _eval_kwargs(preset, ev.apple_prob, ev.random_textures,
                                                 goal_cell=cell),
                                    planning_map=pm.name, planning_side=side))
    a = preset.attention
    if a is not None:
        for strip in a.strips:
            ids = ((strip.train_map,) if strip.train_map is not None
                   else _first_ids(a.train_map_set, strip.train_maps, ""))
            entry = model(strip.train_stage, a.train_map_set, ids)
            entry["attention"][strip.label] = AttentionSpec(strip.label, strip.stage,
                                                            strip.map_set, strip.map_id)
    return grid


def expand(preset: Preset) -> list[Trial]:
    """Every trial of ``preset``, in a stable order: per seed, the learner's trials (one per
    distinct TrainSpec, merged across studies), then each eval-only agent's trials (one per
    distinct evaluation of the grid).

    With ``agent = "nav_a3c"`` the eval-only agents are the baselines; with a baseline as the
    agent it joins them (nothing is trained, and the attention study does not apply).
    """
    eval_only = [b for b in dict.fromkeys(preset.baselines) if b != LEARNER]
    if preset.agent != LEARNER and preset.agent not in eval_only:
        eval_only.insert(0, preset.agent)
    trials: list[Trial] = []
    for seed in preset.seeds:
        grid = _learner_grid(preset, seed)
        if preset.agent == LEARNER:
            trials += [Trial(LEARNER, seed, preset.workers, spec, tuple(entry["evals"].values()),
                             tuple(entry["attention"].values())) for spec, entry in grid.items()]
        distinct: dict[str, EvalSpec] = {}
        for entry in grid.values():
            for label, spec in entry["evals"].items():
                distinct.setdefault(label, spec)
        for agent in eval_only:
            trials += [Trial(agent, seed, preset.workers, None, (spec,))
                       for spec in distinct.values()]
    ids = [t.id for t in trials]
    if len(set(ids)) != len(ids):
        raise ValueError("the grid has two equal trials; check the preset for repeated entries")
    return trials


def check_trials(trials: Sequence[Trial]) -> None:
    """Fails early (ValueError) on what would make trials fail later: an agent that is not in the
    registry, an A3C configuration that does not validate."""
    from mjnav.agents.registry import check_agent

    for agent in dict.fromkeys(t.agent for t in trials if t.train is None):
        check_agent(agent)
    for spec in dict.fromkeys(t.train for t in trials if t.train is not None):
        spec.a3c_config()


# ----------------------------------------------------------------------------------------------
# 3. Running one trial
# ----------------------------------------------------------------------------------------------

def trial_dir(root, trial_id: str) -> Path:
    """``ROOT/trials/ID``."""
    return Path(root) / TRIALS_DIR / trial_id


def nav_a3c_agent(checkpoint: str, env, seed: int = 0):
    """A :class:`~mjnav.agents.nav_a3c_agent.NavA3CAgent` on ``checkpoint`` with one torch
    thread (the cores belong to the evaluation's worker processes)."""
    import torch

    from mjnav.agents.nav_a3c_agent import NavA3CAgent

    torch.set_num_threads(1)
    return NavA3CAgent(checkpoint, env, seed=seed)


def train_model(spec: TrainSpec, out_dir) -> Path:
    """Trains ``spec`` into ``out_dir`` (resuming a run cut short); returns its checkpoint.

    A finished run (its checkpoint at ``spec.steps``) is not trained again; a run killed before
    its first checkpoint starts over.
    """
    from mjnav import train

    out = Path(out_dir)
    config = spec.a3c_config()
    ckpt = out / train.CHECKPOINT_NAME
    resume = False
    if (out / "config.json").exists():
        if ckpt.is_file():
            if train.load_checkpoint(ckpt).global_step >= config.total_steps:
                return ckpt
            resume = True
        else:
            shutil.rmtree(out)
    summary = train.train(config, out, resume=resume, show_progress=False)
    if summary["interrupted"]:
        raise KeyboardInterrupt
    if summary["global_step"] < config.total_steps:
        raise RuntimeError(f"training stopped at step {summary['global_step']} of "
                           f"{config.total_steps}")
    return ckpt


def result_rows(trial: Trial, spec: EvalSpec, rows: Sequence[dict]) -> list[dict]:
    """evaluate()'s summary rows with the trial's and evaluation's tags (:data:`ROW_COLUMNS`)."""
    kw = spec.kwargs()
    cell = kw.get("goal_cell")
    tags = {"study": spec.study, "trial_id": trial.id, "eval_label": spec.label,
            "agent": trial.agent, "seed": trial.seed, "stage": stage_number(spec.stage),
            "train_maps": len(trial.train.map_ids) if trial.train else None,
            "train_steps": trial.train.steps if trial.train else None,
            "random_textures": kw.get("random_textures", True), "apple_prob": kw.get("apple_prob"),
            "planning_map": spec.planning_map, "planning_side": spec.planning_side,
            "goal_cell": f"{cell[0]},{cell[1]}" if cell else None}
    return [{**tags, **{c: r[c] for c in ROW_COLUMNS if c not in tags}} for r in rows]


class _OutputTo:
    """Sends this process's stdout and stderr (file descriptors 1 and 2, so child processes'
    too) to a file while active; restores them after."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self.saved = (os.dup(1), os.dup(2))
        self.file = open(self.path, "a", buffering=1)
        os.dup2(self.file.fileno(), 1)
        os.dup2(self.file.fileno(), 2)
        return self

    def __exit__(self, *exc):
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in zip((1, 2), self.saved):
            os.dup2(saved, fd)
            os.close(saved)
        self.file.close()
        return False


def run_trial(trial: Trial, root, capture_output: bool = False) -> dict:
    """Trains (if the trial has a TrainSpec) and evaluates ``trial`` under ``root``.

    Returns a result dict: ``status`` ("done", "failed" or "interrupted"), ``error`` (the
    traceback, or None), ``elapsed_s``, ``rows`` (:data:`ROW_COLUMNS`), ``checkpoint`` (relative
    to root, or None) and ``attention``.  It does not raise for a failing trial, and it writes
    no result.json: that is the caller's (see :func:`run_suite`).  ``capture_output`` sends the
    trial's output to ``trials/ID/log.txt``.
    """
    start = time.monotonic()
    root = Path(root)
    folder = trial_dir(root, trial.id)
    folder.mkdir(parents=True, exist_ok=True)
    result = {"status": "failed", "error": None, "rows": [], "checkpoint": None, "attention": []}
    output = _OutputTo(folder / TRIAL_LOG) if capture_output else None
    try:
        if output:
            output.__enter__()
        print(f"trial {trial.id} started {time.strftime('%Y-%m-%d %H:%M:%S')}", flush=True)
        agent = trial.agent
        if trial.train is not None:
            ckpt = train_model(trial.train, folder / "train")
            result["checkpoint"] = os.path.relpath(ckpt, root)
            result["attention"] = [{**dataclasses.asdict(a), "checkpoint": result["checkpoint"]}
                                   for a in trial.attention]
            agent = functools.partial(nav_a3c_agent, str(ckpt.resolve()))
        for spec in trial.evals:
            rows = evaluation.evaluate(agent, spec.stage, spec.map_set, list(spec.map_ids),
                                       spec.episodes, folder / "eval" / spec.label,
                                       seed=trial.seed, workers=trial.workers,
                                       task_kwargs=spec.kwargs(), progress=False)
            result["rows"] += result_rows(trial, spec, rows)
        result["status"] = "done"
    except KeyboardInterrupt:
        result.update(status="interrupted", error="interrupted (SIGINT or SIGTERM)")
    except Exception:  # noqa: BLE001 - a trial's failure is data, recorded and retried.
        result["error"] = traceback.format_exc()
        print(result["error"], file=sys.stderr, flush=True)
    finally:
        if output:
            output.__exit__(None, None, None)
    result["elapsed_s"] = round(time.monotonic() - start, 3)
    return result


# ----------------------------------------------------------------------------------------------
# 4. The results directory and the driver
# ----------------------------------------------------------------------------------------------

def read_result(root, trial_id: str) -> dict | None:
    """A trial's result.json, or None when it has none (or an unreadable one)."""
    path = trial_dir(root, trial_id) / RESULT_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def write_summary(path, rows: Sequence[dict]) -> None:
    """``summary.csv``: the rows with :data:`ROW_COLUMNS` (None as an empty cell), atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=ROW_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: round(v, evaluation.FLOAT_DECIMALS) if isinstance(v, float) else v
                         for k, v in row.items()})
    atomic_write_text(Path(path), buffer.getvalue())


def claim_root(root, preset: Preset) -> None:
    """Makes ``root`` this preset's results directory, or refuses (ValueError) one that holds
    another preset's study (the execution-only keys ``max_retries``, ``name`` and
    ``description`` may differ)."""
    root = Path(root)
    saved = root / PRESET_FILE
    if saved.exists():
        try:
            existing = parse_preset(saved.read_text(), name=str(saved))
        except ValueError as exc:
            raise ValueError(f"{root} holds an unreadable {PRESET_FILE} ({exc}); use another "
                             "--out") from None
        old, new = existing.study_dict(), preset.study_dict()
        if old != new:
            differ = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise ValueError(f"{root} holds the results of another preset (its {PRESET_FILE} "
                             f"differs in: {', '.join(differ)}); use another --out, or the "
                             f"same preset to resume")
        if saved.read_text() == preset.source:
            return
    elif (root / TRIALS_DIR).exists():
        raise ValueError(f"{root} holds trials but no {PRESET_FILE}; use another --out")
    atomic_write_text(saved, preset.source)


@dataclass
class SuiteReport:
    """What :func:`run_suite` returns: every trial's latest result and all finished rows."""

    root: Path
    trials: list[Trial]
    results: dict[str, dict]    # trial id -> its result.json (absent: never finished here).
    rows: list[dict]

    @property
    def not_done(self) -> list[str]:
        """Ids of the trials that have not finished: their latest attempt failed (or none ran)."""
        return [t.id for t in self.trials
                if self.results.get(t.id, {}).get("status") != "done"]


def _clock(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f}s"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s" if m else f"{s}s"


def _write_outputs(root: Path, trials: Sequence[Trial], results: dict[str, dict]) -> list[dict]:
    rows = [row for t in trials if results.get(t.id, {}).get("status") == "done"
            for row in results[t.id]["rows"]]
    write_summary(root / SUMMARY_FILE, rows)
    strips = [{**strip, "trial_id": t.id, "image_size": t.train.image_size,
               "episode_steps": t.train.episode_steps}
              for t in trials if t.attention and results.get(t.id, {}).get("status") == "done"
              for strip in results[t.id]["attention"]]
    if any(t.attention for t in trials):
        atomic_write_text(root / ATTENTION_FILE, json.dumps(
            {"note": "checkpoint paths are relative to this directory", "strips": strips},
            indent=2) + "\n")
    return rows


def run_suite(preset, root, backend, log: Callable[[str], None] | None = None) -> SuiteReport:
    """Runs every trial of ``preset`` (a :class:`Preset`, a shipped name or a TOML path) that has
    not finished in ``root``; returns the :class:`SuiteReport`.

    ``backend``: a :mod:`mjnav.backends` backend, e.g. ``LocalBackend()`` (the backends sit above
    this module and call :func:`run_trial`).  ``log``: where the progress lines go besides ``suite.log``
    (default: stdout).  A failed trial is run again, up to ``max_retries`` times in this call.
    Ctrl-C or SIGTERM stops the running trials (they keep their checkpoints and episodes) and
    raises KeyboardInterrupt; the same call again resumes.  A second process running a suite into
    ``root`` is refused (:class:`mjnav.files.DirectoryLocked`, naming the holder's pid).
    """
    preset = preset if isinstance(preset, Preset) else load_preset(preset)
    root = Path(root).resolve()
    trials = expand(preset)
    check_trials(trials)
    with DirectoryLock(root, f"suite {preset.name}"), sigterm_as_interrupt():
        claim_root(root, preset)
        return _run_trials(preset, root, trials, backend, log)


def _run_trials(preset: Preset, root: Path, trials: list[Trial], backend, log) -> SuiteReport:
    log_file = open(root / LOG_FILE, "a", buffering=1)
    say = log or (lambda line: print(line, flush=True))

    def emit(line: str) -> None:
        line = f"[{time.strftime('%H:%M:%S')}] {line}"
        say(line)
        log_file.write(line + "\n")

    results = {t.id: r for t in trials if (r := read_result(root, t.id)) is not None}
    todo = deque(t for t in trials if results.get(t.id, {}).get("status") != "done")
    total = len(trials)
    count = lambda status: sum(1 for r in results.values() if r.get("status") == status)  # noqa: E731
    tries_now: dict[str, int] = {}
    start = time.monotonic()
    try:
        backend.open(list(todo))
        emit(f"suite {preset.name!r}: {total} trials, {total - len(todo)} already done, "
             f"{len(todo)} to run; backend {backend.describe()}; results in {root}")
        while todo or backend.running():
            while todo and backend.has_room(todo[0]):
                trial = todo.popleft()
                tries_now[trial.id] = tries_now.get(trial.id, 0) + 1
                attempt = results.get(trial.id, {}).get("attempts", 0) + 1
                emit(f"start {trial.id} (attempt {attempt}; {', '.join(trial.studies)}; "
                     f"{trial.cpus} cpus)")
                backend.submit(trial, root)
            trial, result = backend.next_result()
            attempts = results.get(trial.id, {}).get("attempts", 0) + 1
            if result["status"] == "interrupted":
                result["status"] = "failed"
            record = {"trial_id": trial.id, "status": result["status"], "attempts": attempts,
                      "elapsed_s": result.get("elapsed_s"), "error": result.get("error"),
                      "agent": trial.agent, "studies": list(trial.studies),
                      "checkpoint": result.get("checkpoint"),
                      "attention": result.get("attention", []), "rows": result.get("rows", []),
                      "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                      "backend": backend.describe(), "spec": trial.spec()}
            atomic_write_text(trial_dir(root, trial.id) / RESULT_FILE,
                              json.dumps(record, indent=2) + "\n")
            results[trial.id] = record
            _write_outputs(root, trials, results)
            progress = (f"{count('done')}/{total} done, {count('failed')} failed, "
                        f"{backend.running()} running, {len(todo)} queued; "
                        f"elapsed {_clock(time.monotonic() - start)}")
            if record["status"] == "done":
                emit(f"done {trial.id} in {_clock(record['elapsed_s'] or 0)} - {progress}")
            else:
                last = (record["error"] or "").strip().splitlines()[-1:] or ["?"]
                retry = tries_now[trial.id] <= preset.max_retries
                emit(f"FAILED {trial.id} after {_clock(record['elapsed_s'] or 0)}: {last[0]} "
                     f"(log: {trial_dir(root, trial.id) / TRIAL_LOG}) - "
                     f"{'will retry' if retry else 'no retries left'} - {progress}")
                if retry:
                    todo.append(trial)
    except BaseException:
        emit("stopping: the running trials are stopped; rerun the same command to resume")
        backend.close(cancel=True)
        log_file.close()
        raise
    backend.close(cancel=False)
    rows = _write_outputs(root, trials, results)
    emit(f"suite {preset.name!r} finished in {_clock(time.monotonic() - start)}: "
         f"{count('done')}/{total} trials done, {total - count('done')} not; {root / SUMMARY_FILE}")
    log_file.close()
    return SuiteReport(root, trials, results, rows)


# ----------------------------------------------------------------------------------------------
# 5. A summary for the terminal
# ----------------------------------------------------------------------------------------------

def _mean(values) -> float:
    values = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return sum(values) / len(values) if values else math.nan


def _group(row: dict) -> str:
    if row["study"] == "stages":
        return f"stage {row['stage']}" + (f" ({row['train_maps']} maps)" if row["stage"] == 5
                                          and row["train_maps"] else "")
    if row["study"] == "unseen":
        k = f"K={row['train_maps']} " if row["train_maps"] else ""
        return f"{k}textures {_tex(bool(row['random_textures']))} apples {row['apple_prob']:g}"
    if row["study"] == "planning":
        return f"{row['planning_map']} {row['planning_side']}"
    return row["eval_label"]


def format_report(rows: Sequence[dict]) -> str:
    """A plain-text table: per study, group (stage, K and variant, planning map and side) and
    agent, the mean over maps of reward, goals, latency 1:>1, distance inefficiency and
    shortest-path rate (the paper's tables)."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["study"], _group(row), row["agent"]), []).append(row)
    header = ("study", "group", "agent", "maps", "reward", "goals", "latency", "DI", "SPR")
    fmt = lambda v: "-" if math.isnan(v) else f"{v:.2f}"  # noqa: E731
    table = [header] + [
        (study, group, agent, str(len(rs)), fmt(_mean(r["reward"] for r in rs)),
         fmt(_mean(r["goals"] for r in rs)), fmt(_mean(r["latency"] for r in rs)),
         fmt(_mean(r["di"] for r in rs)), fmt(_mean(r["shortest_path_rate"] for r in rs)))
        for (study, group, agent), rs in groups.items()]
    widths = [max(len(line[i]) for line in table) for i in range(len(header))]
    return "\n".join("  ".join(c.rjust(w) if i >= 3 else c.ljust(w)
                               for i, (c, w) in enumerate(zip(line, widths))).rstrip()
                     for line in table)
