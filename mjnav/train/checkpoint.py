"""Training checkpoints: written atomically, read with ``weights_only=True``, never with NaN weights.

A checkpoint holds the run's config, the model's and the optimizer's state, the global step,
every worker's RNG streams and the run's counters; only tensors, dicts, lists, numbers and
strings.  The format and its reader for inference live with the agent
(:mod:`mjnav.agents.nav_a3c_agent`); this module adds the training side.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from mjnav.agents.nav_a3c import NavA3C, NavA3CConfig
from mjnav.agents.nav_a3c_agent import (CHECKPOINT_FORMAT, CHECKPOINT_NAME, CHECKPOINT_VERSION,
                                        CheckpointError, policy_from_checkpoint, read_checkpoint)
from mjnav.files import atomic_write
from mjnav.train.config import A3CConfig
from mjnav.train.optim import make_optimizer

__all__ = ["CHECKPOINT_NAME", "Checkpoint", "CheckpointError", "NONFINITE_NAME", "NonFiniteWeights",
           "load_checkpoint", "non_finite_report", "record_non_finite", "restore_training_state",
           "save_checkpoint"]

NONFINITE_NAME = "nonfinite.pt"  # The shared state as it was when it stopped being finite.


class NonFiniteWeights(RuntimeError):
    """The weights went NaN or infinite; the message says which and what was kept."""


@dataclass
class Checkpoint:
    """A loaded, validated checkpoint: ``model`` holds its weights."""

    path: str
    config: A3CConfig
    model: NavA3C
    optimizer_state: dict
    global_step: int
    rng: dict            # {"workers": {rank: worker RNG streams}}
    stats: dict          # updates, episodes, wall_time, worker_restarts


def _clone_state(x):
    if torch.is_tensor(x):
        return x.detach().clone()
    if isinstance(x, dict):
        return {k: _clone_state(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clone_state(v) for v in x]
    if isinstance(x, tuple):
        return tuple(_clone_state(v) for v in x)
    return x


def non_finite_report(model: NavA3C, optimizer) -> str:
    """Where ``model``'s weights are not finite, and what the optimizer's state holds there.

    One entry per non-finite parameter, ``NAME: N of SIZE elements (exp_avg A, exp_avg_sq B of
    them non-finite; step S; largest finite |w| W)``: how many of its elements are NaN or
    infinite, how many of the optimizer's moments at those elements are too, its step counter
    and its largest finite weight.  Moments that stayed finite where a weight did not point at
    the step's arithmetic, not at a gradient.  Empty when every weight is finite.
    """
    parts = []
    for (name, p), st in zip(model.named_parameters(), optimizer.state):
        bad = ~torch.isfinite(p.detach())
        n_bad = int(bad.sum())
        if not n_bad:
            continue
        moments = ", ".join(f"{k} {int((~torch.isfinite(v[bad])).sum())}"
                            for k, v in st.items() if k != "step")
        finite = p.detach()[~bad]
        largest = f"{float(finite.abs().max()):.3g}" if finite.numel() else "none"
        parts.append(f"{name}: {n_bad} of {p.numel()} elements ({moments} of them non-finite; "
                     f"step {int(st['step'])}; largest finite |w| {largest})")
    return "; ".join(parts)


def record_non_finite(run_dir, model: NavA3C, optimizer, global_step: int) -> str:
    """For weights that are not finite: keeps the state for a post-mortem and says where it went wrong.

    Writes the weights and optimizer state as they are, NaN included, to
    ``run_dir/``:data:`NONFINITE_NAME` (``torch.load(..., weights_only=True)`` gives ``{"model",
    "optimizer", "global_step"}``; no checkpoint, training never reads it) and returns
    :func:`non_finite_report` naming that file.  Returns "" (writing nothing) when all are finite.
    """
    report = non_finite_report(model, optimizer)
    if not report:
        return ""
    dump = Path(run_dir) / NONFINITE_NAME
    obj = {"model": _clone_state(dict(model.state_dict())),
           "optimizer": _clone_state(optimizer.state_dict()), "global_step": int(global_step)}
    atomic_write(dump, lambda f: torch.save(obj, f))
    return f"{report} (the state as it was: {dump})"


def save_checkpoint(path, config: A3CConfig, model: NavA3C, optimizer, global_step: int,
                    worker_rng: dict, stats: dict) -> None:
    """Writes a checkpoint atomically.

    For weights that are not finite it writes none: it raises :class:`NonFiniteWeights` with
    :func:`record_non_finite`'s report (the state goes to :data:`NONFINITE_NAME` beside ``path``).
    """
    report = record_non_finite(Path(path).parent, model, optimizer, global_step)
    if report:
        raise NonFiniteWeights(f"the weights are not finite at step {global_step}: {report}; "
                               f"{path} keeps the last finite checkpoint")
    obj = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "config": config.to_dict(),
           "model": _clone_state(dict(model.state_dict())),
           "optimizer": _clone_state(optimizer.state_dict()), "global_step": int(global_step),
           "rng": {"workers": {int(k): _clone_state(v) for k, v in worker_rng.items()}},
           "stats": json.loads(json.dumps(stats))}
    atomic_write(path, lambda f: torch.save(obj, f))


def load_checkpoint(path, expected: A3CConfig | NavA3CConfig | None = None) -> Checkpoint:
    """Loads and validates a checkpoint.

    Raises :class:`CheckpointError` naming ``path`` for a missing, truncated or corrupt file, a
    file that is no mjnav A3C checkpoint, an invalid config or global step, weights that do not
    fit the NavA3C architecture in its config or are not finite, or an architecture other than
    ``expected``'s (an A3CConfig or NavA3CConfig).
    """
    raw = read_checkpoint(path)
    path = str(path)
    try:
        config = A3CConfig.from_dict(raw["config"])
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: its config is invalid: {exc}") from None
    step = raw["global_step"]
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise CheckpointError(f"{path}: its global_step must be an int >= 0, got {step!r}")
    if expected is not None:
        want = expected.net if isinstance(expected, A3CConfig) else expected
        if want != config.net:
            diff = [f"{k}: checkpoint {v!r}, expected {want.to_dict()[k]!r}"
                    for k, v in config.net.to_dict().items() if want.to_dict()[k] != v]
            raise CheckpointError(f"{path}: wrong architecture: {'; '.join(diff)}")
    model = policy_from_checkpoint(raw, path)
    return Checkpoint(path=path, config=config, model=model, optimizer_state=raw["optimizer"],
                      global_step=step, rng=raw["rng"], stats=raw["stats"])


def restore_training_state(config: A3CConfig, ckpt: Checkpoint | None):
    """The shared model and optimizer of a run: fresh (seeded init) or restored from ``ckpt``.

    Both are in shared memory, ready to hand to the workers.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = NavA3C(config.net)
    if ckpt is not None:
        model.load_state_dict(ckpt.model.state_dict())
    model.share_memory()
    optimizer = make_optimizer(config, model.parameters())
    if ckpt is not None:
        try:
            optimizer.load_state_dict(ckpt.optimizer_state)
        except (ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{ckpt.path}: its optimizer state does not fit the "
                                  f"{config.optimizer} optimizer of this model: {exc}") from None
    return model, optimizer
