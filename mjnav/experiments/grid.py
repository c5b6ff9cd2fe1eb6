"""The grid: a preset expanded into trials (an optional training run and its evaluations)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
from dataclasses import dataclass
from typing import Sequence

from mjnav.experiments.preset import (LEARNER, PLANNING_STAGE, RANDOM_MAP_STAGE, SIDES, STAGES,
                                      STUDIES, Preset, first_ids, frozen, thawed)


def stage_number(stage: str) -> int:
    """1-5: the paper's number of a stage name."""
    return STAGES.index(stage) + 1


def _pairs(d: dict) -> tuple:
    return tuple(sorted((k, frozen(v)) for k, v in d.items()))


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

    def task_spec(self):
        """The :class:`~mjnav.suite.TaskSpec` this run trains on."""
        from mjnav.suite import TaskSpec

        return TaskSpec.on_maps(self.stage, self.map_ids, map_set=self.map_set,
                                image_size=self.image_size, episode_steps=self.episode_steps,
                                apple_prob=self.apple_prob, random_textures=self.random_textures)

    def a3c_config(self):
        """The :class:`~mjnav.train.A3CConfig` of this run (validates it)."""
        from mjnav.train import A3CConfig, named_config

        d = named_config(self.config)
        d |= {"task": self.task_spec().to_dict(), "total_steps": self.steps,
              "workers": self.workers, "seed": self.seed, "eval_episodes": 0}
        for key, value in self.a3c:
            if key == "net" and isinstance(value, tuple):
                d["net"] = {**d.get("net", {}), **dict(value)}
            else:
                d[key] = thawed(value)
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

    def task_spec(self):
        """The :class:`~mjnav.suite.TaskSpec` evaluated, on the first of ``map_ids``."""
        from mjnav.suite import TaskSpec

        return TaskSpec.on_maps(self.stage, self.map_ids[:1], map_set=self.map_set,
                                **dict(self.task_kwargs))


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


def texture_label(on: bool) -> str:
    """"on" or "off", as trial ids and tables name random textures."""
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
                entry = model(stage, s.map_set, first_ids(s.map_set, s.random_map_train_maps, ""))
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
            entry = model(RANDOM_MAP_STAGE, u.train_map_set, first_ids(u.train_map_set, k, ""))
            for tex in u.random_textures:
                for apples in u.apple_probs:
                    add(entry, EvalSpec(f"unseen-textures_{texture_label(tex)}-apples_{apples:g}", "unseen",
                                        RANDOM_MAP_STAGE, u.test_map_set, u.test_maps,
                                        ev.episodes, _eval_kwargs(preset, apples, tex)))
    p = preset.planning
    if p is not None:
        entry = model(RANDOM_MAP_STAGE, p.train_map_set,
                      first_ids(p.train_map_set, p.train_maps, ""))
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
                   else first_ids(a.train_map_set, strip.train_maps, ""))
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
