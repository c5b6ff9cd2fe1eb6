"""A trained NavA3C as an :class:`~mjnav.agents.base.Agent`: load a checkpoint, act with its LSTM.

    from mjnav.agents.nav_a3c_agent import NavA3CAgent, is_checkpoint_path
    agent = NavA3CAgent("runs/NAME/checkpoint.pt", env, seed=0)   # or the run directory
    agent.reset(); action = agent.act(timestep)

The checkpoint is read with ``torch.load(weights_only=True)`` by :func:`read_checkpoint` and
:func:`policy_from_checkpoint`, so a bad file (truncated, another format, weights that do not
fit, NaN weights) gives a one-line :class:`CheckpointError` (a ValueError) naming it.  The
trainer (:mod:`mjnav.train.checkpoint`) writes the format and reads the rest of it.
"""

from __future__ import annotations

import os

import dm_env
import numpy as np
import torch

from mjnav.agents.nav_a3c import NavA3C, NavA3CConfig, choose_actions, non_finite_parameters, policy_step, \
    velocity_features

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_FORMAT = "mjnav-a3c-checkpoint"
# 2: NavA3CConfig gained reward_input_scale and velocity_input, and the loss weights moved to
# the training config; version-1 checkpoints were trained with other inputs.
CHECKPOINT_VERSION = 2
CHECKPOINT_SUFFIXES = (".pt", ".pth")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and the problem."""


def read_checkpoint(path) -> dict:
    """The raw contents of an mjnav A3C checkpoint (``torch.load(weights_only=True)``).

    Raises :class:`CheckpointError` naming ``path`` for a missing, truncated or corrupt file,
    a file that is no mjnav A3C checkpoint, or another format version.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: no checkpoint file there")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # zip reader errors, EOFError, UnpicklingError, ...
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt file?): "
                              f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}") from None
    if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an mjnav A3C checkpoint (no format={CHECKPOINT_FORMAT!r} entry)")
    if raw.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {raw.get('version')!r}; this mjnav reads "
                              f"version {CHECKPOINT_VERSION} (retrain with this version)")
    missing = [k for k in ("config", "model", "optimizer", "global_step", "rng", "stats") if k not in raw]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    return raw


def policy_from_checkpoint(raw: dict, path) -> NavA3C:
    """The NavA3C network of a :func:`read_checkpoint` dict, its weights loaded and checked finite."""
    try:
        net = NavA3CConfig.from_dict(raw["config"]["net"])
    except (ValueError, TypeError, KeyError) as exc:
        raise CheckpointError(f"{path}: its network config is invalid: {exc}") from None
    model = NavA3C(net)
    try:
        model.load_state_dict(raw["model"])
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise CheckpointError(f"{path}: wrong architecture: its weights do not fit the NavA3C of "
                              f"its config: {' '.join(str(exc).split())[:500]}") from None
    bad = non_finite_parameters(model)
    if bad:
        raise CheckpointError(f"{path}: its weights are not finite (NaN or infinity in "
                              f"{', '.join(bad[:5])}{' ...' if len(bad) > 5 else ''}); use an earlier checkpoint")
    return model


def is_checkpoint_path(arg) -> bool:
    """Whether a ``--policy`` / ``--checkpoint`` value names a checkpoint rather than an agent.

    True for a path ending in ``.pt`` or ``.pth`` (existing or not, so a missing file is reported
    as such instead of as an unknown agent), for a run directory holding ``checkpoint.pt``, and for
    an existing file given with a directory part (``./model.bin``).
    """
    if not isinstance(arg, (str, os.PathLike)):
        return False
    text = os.fspath(arg)
    if text.lower().endswith(CHECKPOINT_SUFFIXES):
        return True
    if os.path.isdir(text):
        return os.path.isfile(os.path.join(text, CHECKPOINT_NAME))
    return os.sep in text and os.path.isfile(text)


def resolve_checkpoint_path(arg) -> str:
    """The checkpoint file that ``arg`` names: the file itself, or a run directory's checkpoint.pt."""
    text = os.fspath(arg)
    return os.path.join(text, CHECKPOINT_NAME) if os.path.isdir(text) else text


class NavA3CAgent:
    """Acts with a NavA3C network, carrying its LSTM state through the episode.

    ``greedy``: the most likely action instead of a sample (sampling is the default: the
    policy was trained stochastic, and greedy recurrent policies can lock into loops).
    Sampling uses a numpy Generator seeded by ``seed``.
    """

    def __init__(self, checkpoint_path, env: dm_env.Environment, seed: int = 0, greedy: bool = False):
        """Loads ``checkpoint_path`` (a file or run directory); ValueError if it does not fit ``env``."""
        path = resolve_checkpoint_path(checkpoint_path)
        self._setup(policy_from_checkpoint(read_checkpoint(path), path), env, seed, greedy, source=path)

    @classmethod
    def from_model(cls, model: NavA3C, env: dm_env.Environment, seed: int = 0,
                   greedy: bool = False) -> "NavA3CAgent":
        """An agent acting with an in-memory ``model`` (its weights are used, not copied)."""
        agent = cls.__new__(cls)
        agent._setup(model, env, seed, greedy, source="the model")
        return agent

    def _setup(self, model: NavA3C, env, seed: int, greedy: bool, source: str) -> None:
        cfg = model.config
        rgb = env.observation_spec()["rgb"].shape
        if tuple(rgb) != (cfg.image_size, cfg.image_size, 3):
            raise ValueError(f"{source} expects {cfg.image_size}x{cfg.image_size} RGB but the "
                             f"environment gives {rgb[0]}x{rgb[1]}; build it with "
                             f"image_size={cfg.image_size}")
        n = int(env.action_spec().num_values)
        if n != cfg.num_actions:
            raise ValueError(f"{source} has {cfg.num_actions} actions but the environment has {n}")
        self.model = model.eval()
        self.greedy = bool(greedy)
        self._rng = np.random.default_rng(seed)
        self.reset()

    def reset(self) -> None:
        """Zeroes the LSTM state for a new episode."""
        self._state = self.model.initial_state(1)

    def act(self, timestep: dm_env.TimeStep) -> int:
        """The action for ``timestep``'s observation (a first timestep also resets the state)."""
        if timestep.first():
            self.reset()
        obs = timestep.observation
        velocity = velocity_features(obs["velocity"])[None] if self.model.config.velocity_input else None
        with torch.no_grad():
            logits, _, self._state = policy_step(self.model, obs["rgb"][None], [int(obs["prev_action"])],
                                                 [float(obs["prev_reward"])], self._state, velocity)
        return int(choose_actions(logits, self._rng, self.greedy)[0])
