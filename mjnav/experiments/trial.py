"""One trial: train its model (resuming), evaluate it, return the rows."""

from __future__ import annotations

import dataclasses
import functools
import os
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Sequence

from mjnav import evaluate as evaluation
from mjnav.experiments.grid import EvalSpec, TrainSpec, Trial, stage_number
from mjnav.experiments.results import ROW_COLUMNS, TRIAL_LOG, trial_dir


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
    kw = dict(spec.task_kwargs)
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
            rows = evaluation.evaluate(agent, spec.task_spec(), spec.map_set, list(spec.map_ids),
                                       spec.episodes, folder / "eval" / spec.label,
                                       seed=trial.seed, workers=trial.workers, progress=False)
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
