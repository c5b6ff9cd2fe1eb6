"""The supervisor: :func:`train` starts the Hogwild workers, watches them and keeps the run safe.

What it does, in order: validates the config and the run directory (``--resume`` needs an equal
``config.json`` except ``total_steps``), builds the shared model and optimizer (fresh or from
``checkpoint.pt``), starts ``workers`` processes (spawned, never forked: a forked GL context
hangs), then loops: gathers their messages into ``progress.csv`` / TensorBoard / the progress
bar, restarts a crashed worker up to ``max_worker_restarts`` times, warns when the step count
stalls, checkpoints every ``checkpoint_interval_s``.  At the end (or on Ctrl-C / SIGTERM) it
stops the workers, writes a final checkpoint, and evaluates the model with
:func:`mjnav.evaluate.evaluate` into ``eval/`` (plus ``eval.json``, its summary row).

Run directory: ``config.json``, ``progress.csv``, TensorBoard event files, ``checkpoint.pt``
(the latest; also the final one), ``eval/`` and ``eval.json``.
"""

from __future__ import annotations

import functools
import json
import os
import queue as queue_module
import signal
import time
from pathlib import Path

import torch
import torch.multiprocessing as mp

from mjnav.files import DirectoryLock, atomic_write_text
from mjnav.processes import sigterm_as_interrupt
from mjnav.train.checkpoint import (CHECKPOINT_NAME, NonFiniteWeights, load_checkpoint, record_non_finite,
                                    restore_training_state, save_checkpoint)
from mjnav.train.config import A3CConfig
from mjnav.train.progress import RunLog
from mjnav.train.worker import start_worker

START_METHOD = "spawn"        # Never fork: a forked GL context hangs (MEASURED.md).
STOP_JOIN_S = 20.0            # How long the supervisor waits for workers to finish their update.
WORKER_MEMORY_MB = 800        # A worker's budget (benchmarks/train_speed.py prints the measured peak).
MAX_WORKERS_PER_CORE = 4      # Past this, workers mostly wait for a core.


class WorkerFailure(RuntimeError):
    """Every worker crashed more often than ``max_worker_restarts`` allows."""


def check_resume_config(saved: dict, config: A3CConfig, where: str) -> None:
    """Refuses (ValueError) a resumed config that differs from ``saved`` except in total_steps.

    ``saved`` is read as :meth:`A3CConfig.from_dict` reads it (a version-1 config.json too), so
    only real differences are named, ``task.`` and ``net.`` fields one by one.
    """
    try:
        old = A3CConfig.from_dict(saved).to_dict()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot resume {where}: its config.json is not a valid A3C config: {exc}") from None
    new = config.to_dict()
    diff = []
    for key in sorted(set(old) | set(new)):
        if key == "total_steps":
            continue
        if isinstance(old.get(key), dict):
            diff += [f"{key}.{k}: saved {v!r}, now {new[key].get(k)!r}"
                     for k, v in old[key].items() if new[key].get(k) != v]
        elif old.get(key) != new.get(key):
            diff.append(f"{key}: saved {old.get(key)!r}, now {new.get(key)!r}")
    if diff:
        raise ValueError(f"cannot resume {where}: the config differs from its config.json "
                         f"(only total_steps may change): {'; '.join(diff)}")


def read_saved_config(out) -> dict:
    """The config.json of the run in ``out``, for --resume; a clear error when it is unusable."""
    path = Path(out) / "config.json"
    if not path.is_file():
        raise ValueError(f"cannot resume {out}: it has no config.json (start a run there first)")
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise ValueError(f"cannot resume {out}: config.json is not valid JSON: {exc}") from None


def usable_workers(requested: int) -> tuple[int, str | None]:
    """The number of workers to start for ``requested``, and a warning when it had to be capped.

    Capped at ``MAX_WORKERS_PER_CORE`` per core and at the memory available for workers of
    ``WORKER_MEMORY_MB`` each: 500 workers on 2 cores would otherwise spend minutes starting and
    then swap or be killed, with no step taken.
    """
    cores = os.cpu_count() or 1
    limit = MAX_WORKERS_PER_CORE * cores
    available_mb = _available_memory_mb()
    if available_mb is not None:
        limit = min(limit, max(1, int(available_mb // WORKER_MEMORY_MB)))
    if requested <= limit:
        return requested, None
    return limit, (f"a3c: {requested} workers asked for, but this machine has {cores} cores and "
                   f"room for {limit} workers of ~{WORKER_MEMORY_MB} MB; using {limit} "
                   f"(raise envs_per_worker to step more environments per worker)")


def _available_memory_mb() -> float | None:
    """MemAvailable of /proc/meminfo (free memory plus reclaimable cache) in MB, or None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def final_evaluation(config: A3CConfig, checkpoint: Path, out: Path) -> dict:
    """Evaluates ``checkpoint`` on the training task with :func:`mjnav.evaluate.evaluate`; its summary row.

    ``config.eval_episodes`` episodes on the training map (the random-map stage: on the first
    map of its pool), seeded from the run seed, sampled or greedy actions per
    ``config.eval_greedy``.
    """
    from mjnav import evaluate
    from mjnav.agents.nav_a3c_agent import NavA3CAgent

    task = config.task
    map_id = (task.map_ids or (0,))[0]  # A hand-made maze has no id; its row is labelled 0.
    factory = str(checkpoint)
    if config.eval_greedy:
        factory = functools.partial(NavA3CAgent, str(checkpoint), greedy=True)
    (row,) = evaluate.evaluate(factory, task, task.map_set, [map_id], config.eval_episodes,
                               out / "eval", seed=config.seed, workers=1, progress=False,
                               restart_if_agent_changed=True)
    return row


def train(config: A3CConfig, out_dir, resume: bool = False, show_progress: bool | None = None,
          time_limit_s: float | None = None) -> dict:
    """Trains with ``config.workers`` Hogwild processes; writes the run directory ``out_dir``.

    ``resume`` continues from ``out_dir/checkpoint.pt`` (model, optimizer, step count, RNG
    streams; the config must equal ``config.json`` except ``total_steps``).  ``time_limit_s``
    stops training early after that many seconds (a final checkpoint is still written).
    ``show_progress``: the tqdm bar (default: when stderr is a terminal; otherwise a line per
    log interval).  SIGTERM is treated like Ctrl-C while it runs (in the main thread).
    Returns a summary dict (``interrupted`` is True after Ctrl-C, which saves a checkpoint and
    skips the evaluation).  Raises :class:`WorkerFailure` when every worker has crashed past
    ``max_worker_restarts`` (after saving a checkpoint), and
    :class:`~mjnav.train.checkpoint.NonFiniteWeights` when training stops being finite (the last
    finite checkpoint is kept).
    A second process training into the same ``out_dir`` is refused
    (:class:`mjnav.files.DirectoryLocked`, naming the holder's pid).
    """
    out = Path(out_dir)
    with DirectoryLock(out, "train"), sigterm_as_interrupt():
        return _train(config, out, resume, show_progress, time_limit_s)


def _train(config: A3CConfig, out: Path, resume: bool, show_progress: bool | None,
           time_limit_s: float | None) -> dict:
    config_path, ckpt_path = out / "config.json", out / CHECKPOINT_NAME
    ckpt = None
    if resume:
        saved = read_saved_config(out)
        check_resume_config(saved, config, str(out))
        if not ckpt_path.is_file():
            raise ValueError(f"cannot resume {out}: no {CHECKPOINT_NAME} in it yet")
        ckpt = load_checkpoint(ckpt_path, expected=config)
        if ckpt.global_step >= config.total_steps:
            raise ValueError(f"{out} is already at step {ckpt.global_step} >= total_steps "
                             f"{config.total_steps}; pass more steps to train further")
    elif config_path.exists():
        raise ValueError(f"{out} already holds a run (config.json); pass --resume to continue it "
                         "or choose another --out")
    env = config.task.load(config.seed)  # Fail here, not in every worker, on bad env arguments.
    env.close()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(config_path, json.dumps(config.to_dict(), indent=2) + "\n")

    torch.set_num_threads(1)  # The cores belong to the workers.
    shared, optimizer = restore_training_state(config, ckpt)
    start_step = ckpt.global_step if ckpt else 0
    stats0 = ckpt.stats if ckpt else {}
    totals = {"updates": int(stats0.get("updates", 0)), "episodes": int(stats0.get("episodes", 0)),
              "restarts": int(stats0.get("worker_restarts", 0))}
    worker_rng: dict[int, dict] = {int(k): v for k, v in (ckpt.rng.get("workers", {}) if ckpt else {}).items()}
    peak_rss: dict[int, float] = {}

    n_workers, warning = usable_workers(config.workers)
    ctx = mp.get_context(START_METHOD)
    global_step = ctx.Value("q", start_step)
    messages = ctx.Queue()
    stop_event = ctx.Event()
    log = RunLog(out, config.total_steps, start_step, float(stats0.get("wall_time", 0.0)), show_progress)
    if warning:
        log.write(warning)
    groups = f" ({config.update_groups} per rollout)" if config.update_groups > 1 else ""
    log.write(f"a3c: {n_workers} workers x {config.envs_per_worker} environments, "
              f"{config.batch_size} agent steps per update{groups}; run directory {out}")
    if ckpt is not None:
        log.write(f"a3c: resuming from step {start_step} of {config.total_steps}")
    procs: dict[int, object] = {}
    incarnation = dict.fromkeys(range(n_workers), 0)
    restarts = dict.fromkeys(range(n_workers), 0)
    done: set[int] = set()
    failed: set[int] = set()
    nonfinite: list[str] = []
    interrupted = stopped_early = False

    def checkpoint():
        save_checkpoint(ckpt_path, config, shared, optimizer, global_step.value, worker_rng,
                        {**totals, "worker_restarts": totals["restarts"], "wall_time": log.wall_time()})

    def handle(msg):
        kind, rank, payload = msg
        if kind == "episode":
            totals["episodes"] += 1
            log.episode(payload)
        elif kind == "update":
            totals["updates"] += 1
            log.update(payload)
            if "rng" in payload:
                worker_rng[rank] = payload["rng"]
            if "peak_rss_mb" in payload:
                peak_rss[rank] = max(peak_rss.get(rank, 0.0), payload["peak_rss_mb"])
        elif kind == "done":
            done.add(rank)
            worker_rng[rank] = payload["rng"]
            peak_rss[rank] = max(peak_rss.get(rank, 0.0), payload["peak_rss_mb"])
        elif kind == "nonfinite":
            nonfinite.append(f"worker {rank}: {payload}")
        elif kind == "error":
            log.write(f"a3c: worker {rank} crashed:\n{payload.rstrip()}")

    def drain(timeout: float):
        try:
            handle(messages.get(timeout=timeout))
            for _ in range(10_000):
                handle(messages.get_nowait())
        except queue_module.Empty:
            pass

    def stop_workers(timeout: float):
        stop_event.set()
        deadline = time.monotonic() + timeout
        while any(p.is_alive() for p in procs.values()) and time.monotonic() < deadline:
            drain(0.1)
        for p in procs.values():
            if p.is_alive():
                p.terminate()
        for p in procs.values():
            p.join(timeout=5)
        drain(0.05)

    def spawn(rank):
        procs[rank] = start_worker(ctx, rank, incarnation[rank], config, shared, optimizer,
                                   global_step, messages, stop_event,
                                   rng_state=worker_rng.get(rank) if incarnation[rank] == 0 else None)

    try:
        for rank in range(n_workers):
            spawn(rank)
        t_start = time.monotonic()
        last_log = last_ckpt = last_move = last_warn = t_start
        last_seen_step = start_step
        while True:
            drain(0.25)
            if nonfinite:
                stop_workers(STOP_JOIN_S)
                report = record_non_finite(out, shared, optimizer, global_step.value)
                where = f" Non-finite weights: {report}." if report else ""
                raise NonFiniteWeights(f"training stopped at step {global_step.value}: "
                                       f"{'; '.join(nonfinite)}.{where} {ckpt_path} keeps the last "
                                       "finite checkpoint; lower --lr or --grad-clip and resume from it")
            step = global_step.value
            log.tick(step)
            now = time.monotonic()
            for rank, p in list(procs.items()):
                if p.is_alive() or rank in done or rank in failed:
                    continue
                p.join()
                drain(0.05)  # Its traceback, if it sent one.
                if rank in done:
                    continue
                if step >= config.total_steps and p.exitcode == 0:
                    done.add(rank)
                    continue
                log.write(f"a3c: worker {rank} exited with status {p.exitcode}"
                          + ("" if p.exitcode == 1 else " (no traceback: killed by a signal?)"))
                if restarts[rank] < config.max_worker_restarts:
                    restarts[rank] += 1
                    totals["restarts"] += 1
                    incarnation[rank] += 1
                    log.write(f"a3c: restarting worker {rank} "
                              f"({restarts[rank]}/{config.max_worker_restarts})")
                    spawn(rank)
                else:
                    failed.add(rank)
                    log.write(f"a3c: worker {rank} failed {restarts[rank] + 1} times; not restarting")
            if failed and len(failed) + len(done) == n_workers and not done:
                checkpoint()
                raise WorkerFailure(f"all {n_workers} workers failed (tracebacks above); "
                                    f"checkpoint saved at step {global_step.value} in {ckpt_path}")
            if step >= config.total_steps or len(done | failed) == n_workers:
                break
            if time_limit_s is not None and now - t_start >= time_limit_s:
                stopped_early = True
                break
            if step != last_seen_step:
                last_seen_step, last_move = step, now
            elif now - last_move >= config.stall_timeout_s and now - last_warn >= config.stall_timeout_s:
                last_warn = now
                states = ", ".join(f"worker {r}: {'alive' if p.is_alive() else f'exit {p.exitcode}'}"
                                   for r, p in procs.items())
                log.write(f"a3c: no progress for {now - last_move:.0f} s at step {step} ({states})")
            if now - last_log >= config.log_interval_s:
                log.row(step, totals)
                last_log = now
            if now - last_ckpt >= config.checkpoint_interval_s:
                checkpoint()
                last_ckpt = now
        stop_workers(STOP_JOIN_S)
        log.tick(global_step.value)
        log.row(global_step.value, totals)
        checkpoint()
    except KeyboardInterrupt:
        interrupted = True
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # Let the save finish.
        try:
            log.write(f"a3c: interrupted; stopping workers and saving {ckpt_path}")
            stop_workers(3.0)
            checkpoint()
        finally:
            signal.signal(signal.SIGINT, previous)
    finally:
        for p in procs.values():
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)
        messages.cancel_join_thread()
        log.close()

    summary = {"out": str(out), "global_step": int(global_step.value), "start_step": start_step,
               "interrupted": interrupted, "stopped_early": stopped_early,
               "wall_time": log.wall_time(), "updates": totals["updates"],
               "episodes": totals["episodes"], "worker_restarts": totals["restarts"],
               "workers": n_workers, "envs_per_worker": config.envs_per_worker,
               "worker_peak_rss_mb": {int(k): v for k, v in sorted(peak_rss.items())},
               "checkpoint": str(ckpt_path)}
    if not interrupted and config.eval_episodes > 0:
        row = final_evaluation(config, ckpt_path, out)
        row = {**row, "global_step": summary["global_step"]}
        atomic_write_text(out / "eval.json", json.dumps(row, indent=2, default=float) + "\n")
        summary["eval"] = row
    return summary
