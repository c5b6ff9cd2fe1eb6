"""Evaluation harness: run an agent for E episodes on each of some maps and tabulate the metrics.

    from mjnav.evaluate import evaluate
    rows = evaluate("random", "random_goal_random_spawn_static_map", "09x09-training",
                    [127, 169], episodes=20, out_dir="results/random", workers=2)

What happens, in order:

1. Every argument is checked in this process, before any worker starts (unknown agent, map id
   outside the set, ``episodes < 1``, ...): a ValueError names the problem.
2. ``out_dir`` is created and locked (:class:`mjnav.files.DirectoryLock`): a second process
   evaluating into it is refused with the holder's pid.  If it already holds a ``config.json``
   with episodes, it must equal this run's configuration (agent, task, map_set, map_ids,
   episodes, seed, task_kwargs, and a checkpoint agent's SHA-256), otherwise a ValueError names
   the differing keys; if it does, the run *resumes*: episodes already in ``episodes.jsonl`` are
   skipped (a truncated last line, left by a killed run, is dropped).  A checkpoint agent is
   copied to ``agent_checkpoint.pt`` first and every episode runs from that copy, so a
   checkpoint overwritten meanwhile (a live run's) cannot mix two models.
3. The remaining episodes run map by map, in ``workers`` processes started with the "spawn"
   context (never fork: the parent may own a GL context).  Each worker builds one environment per
   map and reuses it across that map's episodes.  ``workers=1`` runs in this process.  A worker
   that dies (an OOM kill) is replaced with a new pool that reruns its episodes, up to
   :data:`POOL_RESTARTS` times.
4. Each finished episode is appended to ``episodes.jsonl`` (one JSON object per line, flushed at
   once) by this process only; ``config.json`` is written atomically before the first episode
   runs.
5. At the end ``summary.csv`` (one row per agent, task and map) is written atomically from all
   the episodes, and its rows are returned.

Determinism.  Episode ``e`` of map ``m`` uses the seed :func:`episode_seed` ``(seed, m, e)``,
for the task's RandomState (reset before ``env.reset()``) and for a fresh agent built with
``factory(env, episode_seed)``, so an episode's record does not depend on the number of workers,
on which worker ran it, or on resuming.  The task's draws (goal, spawn, apples, textures and
every respawn) do not depend on the agent, so two agents evaluated with the same seed face the
same goals and spawns: the comparison is paired.

Maps.  For the static-map stages map ``m`` is the environment's ``map_id``; for the random-map
stage it becomes ``train_map_ids=[m]``, so every episode of a row runs on map ``m`` with the
stage's random goal and spawn.  A hand-made maze can be given as ``task_kwargs={"maze": text}``
(static-map stages); ``map_set`` and ``map_ids`` are then only labels for the rows.

Per-episode metrics (see :mod:`mjnav.metrics` for the definitions):

* latency, distance inefficiency (geodesic and Manhattan) and the shortest-path rate use the
  post-discovery segments: from the respawn after hit ``i`` to hit ``i + 1``;
* SPL (our choice for an episode that keeps going after the goal): success = the goal was
  reached at least once; ``l`` = geodesic from the episode's initial spawn to the goal;
  ``p`` = metres walked until the first hit (the whole episode if never reached).

A summary value is the mean over the episodes where the metric is defined (a latency needs two
hits, a distance inefficiency one complete segment), with the sample std and that count ``_n``;
``latency_rom`` is the paper's ratio of means (:func:`mjnav.metrics.latency_ratio_of_means`),
``latency_rom_low`` and ``latency_rom_high`` its 95% bootstrap interval over the episodes
(:func:`mjnav.metrics.latency_ratio_of_means_ci`).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import multiprocessing
import os
import pickle
import signal
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable, Iterable, Sequence, Union

import numpy as np

from mjnav import metrics
from mjnav.checks import check_fields, check_int, check_int_list
from mjnav.files import DirectoryLock, atomic_write, atomic_write_text, file_sha256
from mjnav.processes import exit_with_parent
from mjnav.suite.spec import FIELDS as TASK_FIELDS
from mjnav.suite.spec import TaskSpec
from mjnav.world import maps

AgentSpec = Union[str, Callable]  # A registry name, or a picklable factory (env, seed) -> Agent.

CONFIG_FILE, EPISODES_FILE, SUMMARY_FILE = "config.json", "episodes.jsonl", "summary.csv"
# The copy of a checkpoint agent that the episodes are run with, so that a checkpoint overwritten
# while it is evaluated (a live run's checkpoint.pt) cannot mix two models in one evaluation.
SNAPSHOT_FILE = "agent_checkpoint.pt"
POOL_RESTARTS = 3  # New process pools after a worker died, before the evaluation gives up.
# Task kwargs that evaluate() sets itself, per map and per episode.
RESERVED_TASK_KWARGS = ("map_set", "map_id", "train_map_ids", "random")
TRAJECTORY_DECIMALS = 3
FLOAT_DECIMALS = 6

SUMMARY_COLUMNS = (
    "agent", "task", "map_set", "map_id", "episodes",
    "reward", "reward_std", "goals", "goals_std",
    "latency", "latency_std", "latency_n", "latency_rom", "latency_rom_low", "latency_rom_high",
    "di", "di_std", "di_n", "di_manhattan", "di_manhattan_std",
    "spl", "spl_std",
    "shortest_path_rate", "shortest_path_rate_std", "shortest_path_rate_n",
)


# ---- seeds and agents ----
def episode_seed(seed: int, map_id: int, episode: int) -> int:
    """The seed of episode ``episode`` (0-based) of map ``map_id``: a uint32 from numpy's SeedSequence."""
    return int(np.random.SeedSequence([int(seed), int(map_id), int(episode)]).generate_state(1)[0])


def agent_label(agent: AgentSpec) -> str:
    """The name recorded for ``agent``: the registry name, or ``module.qualname`` of a factory."""
    if isinstance(agent, str):
        return agent
    module = getattr(agent, "__module__", None) or "?"
    return f"{module}.{getattr(agent, '__qualname__', type(agent).__qualname__)}"


def _agent_factory(agent: AgentSpec) -> Callable:
    if isinstance(agent, str):
        from mjnav.agents.registry import agent_factory
        return agent_factory(agent)
    return agent


# ---- one episode ----
def run_episode(env, factory: Callable, seed: int) -> dict:
    """Runs one episode of ``env`` with a fresh ``factory(env, seed)`` agent; returns its measurements.

    The task's RandomState is reset to ``seed`` first, so the episode is a function of ``seed``,
    the environment's construction arguments and the agent.  The agent is built after
    ``env.reset()``, so it may read the episode's maze, goal and spawn from ``env.task``.  Returns the per-episode fields of an
    ``episodes.jsonl`` record (everything but the labels agent/task/map_set/map_id/episode).
    """
    task = env.task
    task._random = np.random.RandomState(seed)  # dm_control's base.Task keeps it here.
    timestep = env.reset()
    agent = factory(env, seed)
    agent.reset()
    maze, goal = task.maze, tuple(int(v) for v in task.goal_cell)
    positions = [np.asarray(timestep.observation["position"], dtype=np.float64)]
    distances, hits, respawns = [], [], []
    reward, apples, walls = 0.0, 0, 0
    while not timestep.last():
        timestep = env.step(agent.act(timestep))
        events = task.last_events
        reward += float(timestep.reward or 0.0)
        apples += int(events.apples)
        walls += int(events.wall)
        distances.append(float(events.distance))  # Excludes the respawn teleport.
        positions.append(np.asarray(timestep.observation["position"], dtype=np.float64))
        if events.goal:
            hits.append(len(distances))  # 1-based step.
            respawns.append(tuple(float(v) for v in events.respawn_position))

    # Post-discovery segment k runs from the respawn after hit k to hit k + 1.  The agent stands
    # on positions[hits[k]] (the respawn point) .. positions[hits[k+1] - 1], then enters the goal.
    n_segments = max(len(hits) - 1, 0)
    seg_spawns = [maze.cell_at(*respawns[k]) for k in range(n_segments)]
    visited = []
    for k in range(n_segments):
        cells = [maze.cell_at(*p) for p in positions[hits[k]:hits[k + 1]]] + [goal]
        visited.append([list(c) for i, c in enumerate(cells) if i == 0 or c != cells[i - 1]])
    spr = metrics.shortest_path_rate(maze, list(zip(seg_spawns, visited)), goal)
    total = sum(distances[:hits[0]]) if hits else sum(distances)
    r = lambda x: round(float(x), FLOAT_DECIMALS)  # noqa: E731
    return {
        "seed": int(seed),
        "steps": len(distances),
        "reward": r(reward),
        "goals": len(hits),
        "hit_steps": hits,
        "apples": apples,
        "wall_touches": walls,
        "goal_cell": list(goal),
        "spawn_cell": list(maze.cell_at(*positions[0])),
        "segment_path_lengths": [r(x) for x in metrics.segment_path_lengths(distances, hits)],
        "segment_shortest_lengths": [r(metrics.geodesic_distance(maze, respawns[k], goal))
                                     for k in range(n_segments)],
        "segment_manhattan_lengths": [r(metrics.manhattan_distance(maze, seg_spawns[k], goal))
                                      for k in range(n_segments)],
        "spl_success": bool(hits),
        "spl_path_length": r(total),
        "spl_shortest_length": r(metrics.geodesic_distance(maze, positions[0], goal)),
        "segment_spawn_cells": [list(c) for c in seg_spawns],
        "segment_visited_cells": visited,
        "shortest_path_rate": None if math.isnan(spr) else r(spr),
        "trajectory": np.round(np.array(positions), TRAJECTORY_DECIMALS).tolist(),
    }


class _Job:
    """What a worker needs to build environments and run episodes; picklable.

    ``agent`` is what the worker builds agents from (for a checkpoint, the run's snapshot copy);
    ``label`` is the name recorded in every record; ``spec`` is the task, put on each map with
    :meth:`~mjnav.suite.TaskSpec.on_map`; ``map_set`` is the rows' label.
    """

    def __init__(self, agent: AgentSpec, label: str, spec: TaskSpec, map_set: str, seed: int):
        self.agent, self.label, self.spec, self.map_set, self.seed = agent, label, spec, map_set, seed
        self._env, self._env_map = None, None

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("_env", "_env_map")}

    def __setstate__(self, state):
        self.__dict__.update(state, _env=None, _env_map=None)

    def env_for(self, map_id: int):
        """The environment of ``map_id``, built once; the previous map's one is closed."""
        if self._env_map != map_id:
            self.close()
            self._env = self.spec.on_map(map_id).load(self.seed)
            self._env_map = map_id
        return self._env

    def run(self, map_id: int, episode: int) -> dict:
        """The ``episodes.jsonl`` record of one episode."""
        seed = episode_seed(self.seed, map_id, episode)
        measured = run_episode(self.env_for(map_id), _agent_factory(self.agent), seed)
        return {"agent": self.label, "task": self.spec.stage, "map_set": self.map_set,
                "map_id": int(map_id), "episode": int(episode), **measured}

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env, self._env_map = None, None


_WORKER_JOB: _Job | None = None


def _init_worker(job: _Job) -> None:
    global _WORKER_JOB
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle.
    # One torch thread per worker: the workers share the cores already, and a batch-1 policy
    # gains nothing from intra-op threads (set before torch is imported, or on it if it is).
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    else:
        os.environ["OMP_NUM_THREADS"] = "1"
    _WORKER_JOB = job
    exit_with_parent()


def _worker_run(map_id: int, episode: int) -> dict:
    return _WORKER_JOB.run(map_id, episode)


def _run_pending(job: _Job, pending: list[tuple[int, int]], workers: int) -> Iterable[dict]:
    """Yields the records of ``pending`` (map_id, episode) pairs as they finish.

    A worker process that dies (an OOM kill, a segfault in a driver) breaks the whole pool; the
    episodes it had not returned are then rerun in a new pool, up to :data:`POOL_RESTARTS` times.
    Every episode is a function of its seed, so a rerun gives the record an uninterrupted run
    would have given.
    """
    if workers == 1:
        try:
            for map_id, episode in pending:
                yield job.run(map_id, episode)
        finally:
            job.close()
        return
    remaining = list(pending)
    for attempt in range(POOL_RESTARTS + 1):
        lost = yield from _run_pool(job, remaining, workers)
        if not lost:
            return
        remaining = lost
        if attempt < POOL_RESTARTS:
            print(f"evaluate: a worker process died; rerunning {len(lost)} episode(s) in a new "
                  f"pool (restart {attempt + 1} of {POOL_RESTARTS})", file=sys.stderr, flush=True)
    raise RuntimeError(
        f"evaluation workers died {POOL_RESTARTS + 1} times; {len(remaining)} episode(s) not run "
        f"(map, episode): {remaining[:5]}{' ...' if len(remaining) > 5 else ''}; the finished "
        "ones are kept, rerun the same command to resume")


def _run_pool(job: _Job, pending: list[tuple[int, int]], workers: int):
    """Runs ``pending`` in one process pool, yielding records; returns the pairs lost to a dead worker."""
    executor = ProcessPoolExecutor(min(workers, len(pending)), initializer=_init_worker,
                                   initargs=(job,), mp_context=multiprocessing.get_context("spawn"))
    ok = False
    try:
        futures = {executor.submit(_worker_run, m, e): (m, e) for m, e in pending}  # Map-major.
        lost = []
        for future in as_completed(futures):
            try:
                record = future.result()
            except BrokenProcessPool:
                lost.append(futures[future])
                continue
            yield record
        ok = True
        return sorted(lost)
    finally:
        if not ok:  # An error, Ctrl-C or an abandoned generator: stop the workers now.
            for process in list((getattr(executor, "_processes", None) or {}).values()):
                process.terminate()
        executor.shutdown(wait=True, cancel_futures=True)


# ---- files ----
def read_records(path, repair: bool = False) -> list[dict]:
    """The records of an ``episodes.jsonl`` file (empty if it does not exist).

    A last line without its newline, or that is not valid JSON, is what a killed run leaves: it
    is ignored, and with ``repair`` cut from the file so that appending starts on a fresh line.
    A bad line anywhere else raises ValueError naming it.
    """
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    lines = data.split(b"\n")
    complete, tail = lines[:-1], lines[-1]  # tail: text after the last newline.
    records, keep = [], len(data) - len(tail)
    for i, line in enumerate(complete):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(complete) - 1 and not tail:
                keep -= len(line) + 1  # The last complete line is corrupt: a torn write.
                break
            raise ValueError(f"{path}:{i + 1} is not a JSON record; fix or remove the file") from None
    if repair and keep != len(data):
        with open(path, "r+b") as f:
            f.truncate(keep)
    return records


def _write_summary(path: Path, rows: list[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: round(v, FLOAT_DECIMALS) if isinstance(v, float) else v
                         for k, v in row.items()})
    atomic_write_text(path, buffer.getvalue())


# ---- summaries ----
def _nan(value) -> float:
    return math.nan if value is None else float(value)


def summarize_records(records: Iterable[dict]) -> list[dict]:
    """Summary rows, one per (agent, task, map_set, map_id), from ``episodes.jsonl`` records.

    Rows are sorted by that key; within a row, episodes count once each (the first record of an
    episode index wins) and in index order, so the result does not depend on the records' order.
    Each row has the :data:`SUMMARY_COLUMNS`; see the module docstring for the definitions.
    """
    groups: dict[tuple, dict[int, dict]] = {}
    for rec in records:
        key = (rec["agent"], rec["task"], rec["map_set"], rec["map_id"])
        groups.setdefault(key, {}).setdefault(int(rec["episode"]), rec)
    rows = []
    for key in sorted(groups):
        eps = [groups[key][e] for e in sorted(groups[key])]
        row = dict(zip(("agent", "task", "map_set", "map_id"), key), episodes=len(eps))
        per_episode = {
            "reward": [r["reward"] for r in eps],
            "goals": [r["goals"] for r in eps],
            "latency": [metrics.latency_ratio(r["hit_steps"]) for r in eps],
            "di": [metrics.distance_inefficiency(r["segment_path_lengths"],
                                                 r["segment_shortest_lengths"]) for r in eps],
            "di_manhattan": [metrics.distance_inefficiency_manhattan(
                r["segment_path_lengths"], r["segment_manhattan_lengths"]) for r in eps],
            "spl": [metrics.spl([r["spl_success"]], [r["spl_path_length"]],
                                [r["spl_shortest_length"]]) for r in eps],
            "shortest_path_rate": [_nan(r["shortest_path_rate"]) for r in eps],
        }
        for name, values in per_episode.items():
            s = metrics.summarize(values)
            row[name], row[f"{name}_std"] = s["mean"], s["std"]
            if f"{name}_n" in SUMMARY_COLUMNS:
                row[f"{name}_n"] = s["n"]
        row["latency_rom"], row["latency_rom_low"], row["latency_rom_high"] = (
            metrics.latency_ratio_of_means_ci([r["hit_steps"] for r in eps]))
        rows.append({c: row[c] for c in SUMMARY_COLUMNS})
    return rows


def format_summary(rows: Sequence[dict]) -> str:
    """A plain-text table of summary rows (mean +- std), for the terminal."""
    def pm(row, name):
        mean, std = row[name], row.get(f"{name}_std", math.nan)
        if mean is None or (isinstance(mean, float) and math.isnan(mean)):
            return "-"
        return f"{mean:.2f}" if std is None or math.isnan(std) else f"{mean:.2f}±{std:.2f}"

    def with_ci(row, name):
        low, high = row.get(f"{name}_low", math.nan), row.get(f"{name}_high", math.nan)
        if pm(row, name) == "-" or low is None or math.isnan(low):
            return pm(row, name)
        return f"{row[name]:.2f} [{low:.2f}, {high:.2f}]"

    header = ("agent", "map", "n", "reward", "goals", "latency", "lat_rom [95% CI]", "DI", "DI_manh",
              "SPL", "SPR")
    table = [header] + [(
        str(r["agent"]), str(r["map_id"]), str(r["episodes"]), pm(r, "reward"), pm(r, "goals"),
        pm(r, "latency"), with_ci(r, "latency_rom"), pm(r, "di"), pm(r, "di_manhattan"), pm(r, "spl"),
        pm(r, "shortest_path_rate")) for r in rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(header))]
    return "\n".join("  ".join(cell.rjust(w) if i >= 2 else cell.ljust(w)
                               for i, (cell, w) in enumerate(zip(line, widths))).rstrip()
                     for line in table)


# ---- the harness ----
def _check(agent, task, map_set, map_ids, episodes, seed, workers, task_kwargs
           ) -> tuple[TaskSpec, str, list[int]]:
    """The checked task spec (on the first map), the rows' map set and the map ids."""
    from mjnav.agents.registry import check_agent

    if isinstance(agent, str):
        check_agent(agent)
    elif not callable(agent):
        raise ValueError(f"agent must be a registry name or a factory (env, seed) -> Agent, "
                         f"got {agent!r}")
    elif workers > 1:
        try:
            pickle.dumps(agent)
        except Exception as exc:
            raise ValueError(f"agent factory {agent!r} cannot be pickled for worker processes "
                             f"({exc}); use a module-level class or function, or workers=1") from None
    for name, value, low in (("episodes", episodes, 1), ("workers", workers, 1), ("seed", seed, 0)):
        check_int(name, value, low)
    if isinstance(map_ids, (str, bytes)) or not isinstance(map_ids, Iterable):
        raise ValueError(f"map_ids must be a list of ints, got {map_ids!r}")
    map_ids = list(map_ids)
    if not map_ids:
        raise ValueError("map_ids is empty; give at least one map id")
    map_ids = check_int_list("map_ids", map_ids)
    duplicates = sorted({m for m in map_ids if map_ids.count(m) > 1})
    if duplicates:
        raise ValueError(f"map ids {duplicates} are listed more than once")
    task_kwargs = dict(task_kwargs or {})
    if isinstance(task, TaskSpec):
        if task_kwargs:
            raise ValueError("task_kwargs apply with a stage name; a TaskSpec holds its settings")
        if map_set is not None and map_set != task.map_set and task.maze is None:
            raise ValueError(f"map_set {map_set!r} differs from the TaskSpec's {task.map_set!r}")
        spec = task
    else:
        reserved = sorted(set(task_kwargs) & set(RESERVED_TASK_KWARGS))
        if reserved:
            raise ValueError(f"task_kwargs {reserved} are set by evaluate() per map and episode; "
                             "pass map_set and map_ids, and seed")
        check_fields("task_kwargs", task_kwargs, set(TASK_FIELDS) - {"stage", *RESERVED_TASK_KWARGS})
        spec = TaskSpec.on_maps(task, map_ids[:1], map_set=map_set or TaskSpec.map_set, **task_kwargs)
    spec = spec.on_map(map_ids[0])
    if spec.maze is None:
        maps.check_ids(spec.map_set, map_ids)
        for m in map_ids[1:]:
            spec.on_map(m)  # A goal_cell or spawn_cell must fit every map: checked now.
    return spec, map_set or spec.map_set, map_ids


def _recorded_task_kwargs(spec: TaskSpec) -> dict:
    """Every setting of ``spec`` but its stage and maps, as config.json records ``task_kwargs``."""
    d = spec.to_dict()
    for name in ("stage", *RESERVED_TASK_KWARGS):
        d.pop(name, None)
    return d


def evaluate(agent: AgentSpec, task: str, map_set: str, map_ids: Sequence[int], episodes: int,
             out_dir, seed: int = 0, workers: int = 1, task_kwargs: dict | None = None,
             progress: bool = True, restart_if_agent_changed: bool = False) -> list[dict]:
    """Runs ``episodes`` episodes of ``agent`` on each map of ``map_ids``; returns the summary rows.

    ``agent`` is a name from :data:`mjnav.agents.registry.AGENTS` or a factory
    ``(env, seed) -> Agent`` (picklable, e.g. a module-level class, when ``workers > 1``).
    ``task`` is a :class:`~mjnav.suite.TaskSpec` (``map_set`` may then be None) or a nav_maze
    stage with ``task_kwargs``, the spec's other fields (e.g. ``image_size``, ``episode_steps``,
    ``apple_prob``; not map_set, map_id, train_map_ids or random, which this function sets).
    Each map's episodes run on ``task.on_map(map_id)``; config.json records every setting.  ``out_dir`` receives ``config.json``, ``episodes.jsonl``
    and ``summary.csv``; a rerun with the same configuration resumes, one with another
    configuration raises ValueError, and so does one of a checkpoint whose content changed,
    unless ``restart_if_agent_changed`` (the trainer's own evaluation of its latest checkpoint),
    which evaluates the new checkpoint from scratch.  ``progress`` shows a tqdm bar over
    episodes.  See the module docstring for seeding, file formats and metric definitions.
    """
    spec, map_set, map_ids = _check(agent, task, map_set, map_ids, episodes, seed, workers,
                                    task_kwargs)
    config = {"agent": agent_label(agent), "task": spec.stage, "map_set": map_set, "map_ids": map_ids,
              "episodes": int(episodes), "seed": int(seed), "task_kwargs": _recorded_task_kwargs(spec)}
    checkpoint = _checkpoint_of(agent)
    if checkpoint is not None:
        config["agent_sha256"] = file_sha256(checkpoint)
    _try_first_map(agent, spec, map_set, map_ids[0], seed)
    out = Path(out_dir)
    with DirectoryLock(out, f"evaluate {config['agent']}"):
        _check_resumable(out, config, restart_if_agent_changed)
        records = [r for r in read_records(out / EPISODES_FILE, repair=True)
                   if r.get("map_id") in map_ids and 0 <= r.get("episode", -1) < episodes]
        done = {(r["map_id"], r["episode"]) for r in records}
        pending = [(m, e) for m in map_ids for e in range(episodes) if (m, e) not in done]
        if pending:
            atomic_write_text(out / CONFIG_FILE, json.dumps(config, indent=2) + "\n")
            built_from = agent
            if checkpoint is not None:
                built_from = _snapshot(checkpoint, out / SNAPSHOT_FILE, config["agent_sha256"])
            job = _Job(built_from, config["agent"], spec, map_set, int(seed))
            records += _run_and_append(job, pending, workers, out / EPISODES_FILE,
                                       total=len(map_ids) * episodes, progress=progress)
        rows = summarize_records(records)
        _write_summary(out / SUMMARY_FILE, rows)
    return rows


def _try_first_map(agent: AgentSpec, spec: TaskSpec, map_set: str, map_id: int, seed: int) -> None:
    """Builds the first map's environment (and a named agent on it) here, so that a task
    argument the environment refuses (``goal_cell`` on a wall, ``image_size`` out of range, a
    checkpoint for another image size) is reported before any directory or worker exists.
    A factory is not built: it may have side effects of its own."""
    job = _Job(agent, agent_label(agent), spec, map_set, seed)
    try:
        env = job.env_for(map_id)
        if isinstance(agent, str):
            _agent_factory(agent)(env, 0)
    finally:
        job.close()


def _checkpoint_of(agent: AgentSpec) -> str | None:
    """The checkpoint file that ``agent`` names, or None for a registry agent or a factory."""
    from mjnav.agents.nav_a3c_agent import is_checkpoint_path, resolve_checkpoint_path

    if isinstance(agent, str) and is_checkpoint_path(agent):
        path = resolve_checkpoint_path(agent)
        if not Path(path).is_file():
            raise ValueError(f"checkpoint {path} does not exist")
        return path
    return None


def _check_resumable(out: Path, config: dict, restart_if_agent_changed: bool = False) -> None:
    """Raises ValueError unless ``out`` is empty or holds an evaluation of exactly ``config``.

    With ``restart_if_agent_changed``, an evaluation of a checkpoint whose content changed is
    deleted instead (none of it is of the new model), so the new one is evaluated from scratch.
    """
    config_path = out / CONFIG_FILE
    if config_path.exists():
        try:
            existing = _with_full_task_kwargs(json.loads(config_path.read_text(encoding="utf-8")))
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ValueError(f"{config_path} is not valid JSON; remove it or use another out_dir") from None
        differ = [k for k in sorted(set(existing) | set(config)) if existing.get(k) != config.get(k)]
        if differ and not read_records(out / EPISODES_FILE):
            return  # A run that stopped before its first episode: nothing to mix with.
        if "agent_sha256" in differ and restart_if_agent_changed:
            for name in (EPISODES_FILE, SUMMARY_FILE, CONFIG_FILE, SNAPSHOT_FILE):
                (out / name).unlink(missing_ok=True)
            return
        if "agent_sha256" in differ:
            raise ValueError(
                f"{out} holds an evaluation of {config['agent']} as it was before it changed "
                f"(sha256 {str(existing.get('agent_sha256'))[:12]} then, "
                f"{config['agent_sha256'][:12]} now); evaluate the new checkpoint in another out_dir")
        if differ:
            details = "; ".join(f"{k}: {existing.get(k)!r} there, {config.get(k)!r} now"
                                for k in differ)
            raise ValueError(f"{out} holds an evaluation with another configuration ({details}); "
                             "use another out_dir, or the same arguments to resume")
    elif read_records(out / EPISODES_FILE):
        raise ValueError(f"{out / EPISODES_FILE} holds episodes but {config_path} is missing; "
                         "use another out_dir")


def _with_full_task_kwargs(config: dict) -> dict:
    """``config`` with every task setting in ``task_kwargs``, as this version records them.

    Earlier versions recorded only the settings given; reading those through the task's spec
    names the defaults too, so an unchanged evaluation still resumes.
    """
    try:
        spec = TaskSpec.on_maps(config["task"], config["map_ids"][:1], map_set=config["map_set"],
                                **config["task_kwargs"])
    except (KeyError, IndexError, TypeError, ValueError):
        return config  # Not one we can read: compared as it is, and refused if it differs.
    return {**config, "task_kwargs": _recorded_task_kwargs(spec)}


def _snapshot(checkpoint: str, target: Path, sha256: str) -> str:
    """Copies ``checkpoint`` to ``target`` (unless it holds that content already); returns its path.

    Raises ValueError when the checkpoint changed between hashing and copying.
    """
    if not (target.is_file() and file_sha256(target) == sha256):
        data = Path(checkpoint).read_bytes()
        if hashlib.sha256(data).hexdigest() != sha256:
            raise ValueError(f"checkpoint {checkpoint} changed while the evaluation started; "
                             "run it again")
        atomic_write(target, lambda f: f.write(data))
    return str(target)


def _run_and_append(job: _Job, pending: list, workers: int, records_path: Path, total: int,
                    progress: bool) -> list[dict]:
    """Runs ``pending`` episodes, appending each record to ``records_path`` as it finishes."""
    from tqdm import tqdm

    new = []
    bar = tqdm(total=total, initial=total - len(pending), unit="episode", desc=f"eval {job.label}",
               disable=not progress, dynamic_ncols=True)
    try:
        with open(records_path, "a", encoding="utf-8") as f, \
                contextlib.closing(_run_pending(job, pending, workers)) as results:
            for record in results:
                f.write(json.dumps(record) + "\n")
                f.flush()  # A killed run keeps every finished episode.
                new.append(record)
                bar.set_postfix(map=record["map_id"], reward=f"{record['reward']:.1f}",
                                refresh=False)
                bar.update(1)
    finally:
        bar.close()
    return new

