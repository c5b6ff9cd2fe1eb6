"""Every setting of an A3C run in one dataclass, :class:`A3CConfig`, and the named configs.

Two named configs (``mjnav train --config NAME``):

* ``"mjnav"`` (the default): the settings below, chosen so that exploration holds on one
  machine's budget of a few million steps; each field's comment gives its measurement or source.
* ``"paper"``: Dhiman et al. 2018's own settings for fidelity runs: Adam at 1e-4, plain 20-step
  returns, raw rewards in the loss and into LSTM1, entropy cost 1e-3, depth cost 33, one
  environment per worker (the paper ran 16 single-environment threads).

``A3CConfig`` serialises as a run directory's ``config.json``; invalid values raise ValueError
naming the field and what is allowed.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import numpy as np

from mjnav.agents.nav_a3c import NavA3CConfig, depth_crop_for

# The environment arguments that A3CConfig owns itself; task_kwargs may hold the rest.
OWN_TASK_KWARGS = frozenset({"random", "image_size", "map_set", "map_id", "train_map_ids",
                             "apple_prob", "gl_context"})


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


@dataclass
class A3CConfig:
    """Every setting of an A3C run; each comment gives the reason for its default.

    ``net`` is the :class:`NavA3CConfig`; its ``image_size`` follows ``image_size`` here (and its
    depth crop is rescaled when it is still the default rule), its action count the action set.
    ``task_kwargs`` holds further nav_maze arguments (``maze``, ``episode_steps``,
    ``goal_cell``, ``spawn_cell``, ``random_textures``, ``action_set``); the ones with their own
    field here are refused there.
    """

    # --- environment ----------------------------------------------------------------------------
    task: str = "static_goal_static_spawn_static_map"  # A nav_maze stage.
    map_set: str = "09x09-training"
    map_id: int = 127               # Dhiman's first static map; static-map stages only.
    train_map_ids: list[int] | None = None  # Random-map stage: its pool (None: the whole set).
    apple_prob: float = 0.25        # Dhiman: apples on 25% of the candidate cells.
    image_size: int = 84            # Mirowski/Dhiman: 84x84 RGB.
    task_kwargs: dict = field(default_factory=dict)

    # --- length and parallelism -----------------------------------------------------------------
    total_steps: int = 2_000_000    # Agent steps summed over workers and their environments.
    workers: int = 2                # Worker processes: one per core of the 2-core machine class.
    # Environments each worker steps in lockstep, with one batched forward per step.  Measured by
    # benchmarks/train_speed.py (2 workers, map 127, agent steps/s beside env-only in the same
    # run; benchmarks/results/train_speed.md): K=1 0.28-0.39 of env-only, K=4 0.51-0.60, K=8
    # 0.57-0.72 over three runs; one acting forward costs
    # about the same at batch 1 and 8 (its weights, ~6 MB, dominate), so the larger batch is
    # nearly free.  Run-to-run noise on this machine class is +-15% (env-only 430-640 steps/s).
    envs_per_worker: int = 8
    seed: int = 0                   # Model init, and with the worker index every worker's streams.

    # --- returns --------------------------------------------------------------------------------
    # Steps per environment per update (Mnih et al.: 5 on Atari, 20 for DMLab navigation).  10
    # with 8 environments makes batches of 80 samples, the size that lr below is set for; the
    # GAE horizon 1 / (1 - gamma * lambda) is ~17 steps and the value bootstrap carries credit
    # beyond the rollout.
    rollout: int = 10
    gamma: float = 0.99             # Mnih et al.
    # GAE(lambda) (Schulman et al. 2016) instead of plain n-step returns (lambda = 1): goal paths
    # are 69-130 steps on the paper's maps, which plain 20-step returns cross only in 4-6
    # bootstrap hops; lambda = 0.95 is the common choice.
    gae_lambda: float = 0.95
    # Rewards are multiplied by this in the returns (not in the env): a goal's +10 becomes 1, so
    # value targets stay O(1) and the entropy cost below has the meaning it has on Atari, where
    # rewards are clipped to [-1, 1].
    reward_scale: float = 0.1

    # --- loss weights ---------------------------------------------------------------------------
    value_coef: float = 0.5         # ikostrikov/pytorch-a3c and DeepMind's baseline cost 0.5.
    # Against goals worth 1 (reward_scale): IMPALA's DMLab entropy cost, 0.0033 with rewards
    # clipped to [-1, 1] (Espeholt et al. 2018), i.e. ~30x the paper's 1e-3 on raw +10 rewards,
    # which let the policy entropy fall from 1.39 to 0.32 nats by 452k steps
    # (benchmarks/results/learning/map127_static_progress.csv) before the goal was found on most
    # maps.  0.01 with scaled rewards (Atari's, against dense rewards) kept the policy uniform:
    # entropy still 1.356 of 1.386 nats after 96k steps, no goal found.
    entropy_coef: float = 0.003
    # Each depth term is a cross-entropy averaged over 64 cells (~2.08 nats at chance).  At
    # Mirowski's beta_d = 33 the two terms made 13-137 of the total loss against RL terms of
    # 0.5-2 and pushed the gradient norm to 60-117, so the clip at 40 shrank every RL gradient;
    # at 1 the auxiliary terms still shape the encoder without drowning the RL terms.
    depth1_coef: float = 1.0
    depth2_coef: float = 1.0
    loop_coef: float = 1.0          # Mirowski's beta_l = 1.

    # --- optimiser ------------------------------------------------------------------------------
    optimizer: str = "adam"         # Dhiman: Adam; "rmsprop" is Mnih's shared RMSProp.
    # Dhiman used Adam at 1e-4 with 16 threads over up to 1e8 steps.  Adam moves the weights by
    # about lr per update whatever the batch, so per agent step the weights move lr / batch_size:
    # 3e-4 with batches of 20 learned map 127 (benchmarks/results/learning/map127_static.md:
    # reward 24 at 50k steps, 88 at 150k); 1e-3 with batches of 80 moves as far per step, from a
    # gradient that averages 4x more samples.  (At 1e-3 without the encoder's LayerNorm, LSTM1
    # saturated within 44k steps: see NavA3CConfig.encoder_layer_norm.)
    lr: float = 1e-3
    # Linear to 0 at total_steps (Mnih et al. 2016 annealed their learning rates so), or
    # "constant".  On map 127 (stage 1, seed 0, 1M steps; benchmarks/results/learning/
    # map127_stage1_lrlinear.md) a constant 1e-3 peaked at a training reward of 83 near 400k steps
    # and fell back to 55-70; the linear decay kept climbing, past 100 by 550k.
    lr_schedule: str = "linear"
    adam_betas: tuple[float, float] = (0.9, 0.999)  # torch defaults.
    eps: float = 1e-5               # Adam's/RMSprop's epsilon (cleanrl's Adam eps).
    rmsprop_alpha: float = 0.99     # Mnih et al.'s shared RMSProp decay.
    # Global-norm clip for spikes only: with the loss weights above, typical updates have norms
    # well under it (progress.csv logs grad_norm and the clipped fraction of updates).
    max_grad_norm: float = 40.0

    # --- bookkeeping ----------------------------------------------------------------------------
    log_interval_s: float = 10.0    # One progress.csv row (and TensorBoard point) per interval.
    checkpoint_interval_s: float = 300.0
    eval_episodes: int = 10         # Final evaluation episodes (0: none), through mjnav.evaluate.
    # Sampled actions by default: the policy was trained stochastic, and a greedy recurrent
    # policy in a static maze can lock into a loop it never leaves.
    eval_greedy: bool = False
    max_worker_restarts: int = 3    # Per worker; a crashed worker is restarted up to this often.
    stall_timeout_s: float = 300.0  # Warn when the step count has not moved for this long.

    # --- network --------------------------------------------------------------------------------
    net: NavA3CConfig = field(default_factory=NavA3CConfig)

    def __post_init__(self):
        from mjnav import suite
        from mjnav.suite import nav_maze

        if self.task not in nav_maze.STAGES:
            raise ValueError(f"unknown task {self.task!r}; tasks: {', '.join(nav_maze.STAGES)}")
        if not isinstance(self.map_set, str) or not self.map_set:
            raise ValueError(f"map_set must be a map set name, got {self.map_set!r}")
        if not _is_int(self.map_id) or self.map_id < 0:
            raise ValueError(f"map_id must be an int >= 0, got {self.map_id!r}")
        self.map_id = int(self.map_id)
        if self.train_map_ids is not None:
            if nav_maze.STAGES[self.task].static_map:
                raise ValueError(f"train_map_ids applies to the random-map stage only, not {self.task!r}")
            ids = list(self.train_map_ids)
            if not ids or not all(_is_int(i) and i >= 0 for i in ids):
                raise ValueError("train_map_ids must be a non-empty list of map ids, "
                                 f"got {self.train_map_ids!r}")
            self.train_map_ids = [int(i) for i in ids]
        if not _is_number(self.apple_prob) or not 0 <= self.apple_prob <= 1:
            raise ValueError(f"apple_prob must be a number in [0, 1], got {self.apple_prob!r}")
        self.apple_prob = float(self.apple_prob)
        if not isinstance(self.task_kwargs, dict):
            raise ValueError(f"task_kwargs must be a dict, got {type(self.task_kwargs).__name__}")
        allowed = sorted(suite._TASK_KWARGS - OWN_TASK_KWARGS)
        for key in self.task_kwargs:
            if key == "random":
                raise ValueError("task_kwargs['random']: the seed comes from A3CConfig.seed")
            if key in OWN_TASK_KWARGS:
                raise ValueError(f"task_kwargs[{key!r}]: set A3CConfig.{key} instead")
            if key not in allowed:
                raise ValueError(f"unknown task_kwargs key {key!r}; allowed: {', '.join(allowed)}")
        try:
            self.task_kwargs = json.loads(json.dumps(self.task_kwargs))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"task_kwargs must be JSON-serialisable (for config.json): {exc}") from None
        for name, low in (("image_size", 20), ("total_steps", 1), ("workers", 1),
                          ("envs_per_worker", 1), ("seed", 0), ("rollout", 1), ("eval_episodes", 0),
                          ("max_worker_restarts", 0)):
            value = getattr(self, name)
            if not _is_int(value) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
            setattr(self, name, int(value))
        for name in ("gamma", "lr", "eps", "rmsprop_alpha", "max_grad_norm", "log_interval_s",
                     "checkpoint_interval_s", "stall_timeout_s", "reward_scale"):
            value = getattr(self, name)
            if not _is_number(value) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")
            setattr(self, name, float(value))
        for name in ("value_coef", "entropy_coef", "depth1_coef", "depth2_coef", "loop_coef"):
            value = getattr(self, name)
            if not _is_number(value) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a number >= 0, got {value!r}")
            setattr(self, name, float(value))
        if self.gamma > 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not _is_number(self.gae_lambda) or not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gae_lambda must be a number in [0, 1] (1: plain n-step returns), "
                             f"got {self.gae_lambda!r}")
        self.gae_lambda = float(self.gae_lambda)
        if self.rmsprop_alpha >= 1:
            raise ValueError(f"rmsprop_alpha must be in (0, 1), got {self.rmsprop_alpha}")
        betas = tuple(self.adam_betas)
        if len(betas) != 2 or not all(_is_number(b) and 0 <= b < 1 for b in betas):
            raise ValueError(f"adam_betas must be two numbers in [0, 1), got {self.adam_betas!r}")
        self.adam_betas = (float(betas[0]), float(betas[1]))
        if self.optimizer not in ("adam", "rmsprop"):
            raise ValueError(f"optimizer must be 'adam' or 'rmsprop', got {self.optimizer!r}")
        if self.lr_schedule not in ("constant", "linear"):
            raise ValueError(f"lr_schedule must be 'constant' or 'linear', got {self.lr_schedule!r}")
        if not isinstance(self.eval_greedy, bool):
            raise ValueError(f"eval_greedy must be a bool, got {self.eval_greedy!r}")
        self.net = self._fitted_net(nav_maze)

    def _fitted_net(self, nav_maze) -> NavA3CConfig:
        """``net`` with the image size of the env and the action count of its action set."""
        net = self.net
        if isinstance(net, dict):
            net = NavA3CConfig.from_dict(net)
        if not isinstance(net, NavA3CConfig):
            raise ValueError(f"net must be a NavA3CConfig or its dict, got {type(net).__name__}")
        if net.image_size != self.image_size:
            crop = net.depth_crop
            if crop == depth_crop_for(net.image_size, net.depth_grid):
                crop = depth_crop_for(self.image_size, net.depth_grid)
            net = dataclasses.replace(net, image_size=self.image_size, depth_crop=crop)
        action_set = self.task_kwargs.get("action_set", "paper4")
        if action_set in nav_maze.ACTION_SETS and net.num_actions != len(nav_maze.ACTION_SETS[action_set]):
            net = dataclasses.replace(net, num_actions=len(nav_maze.ACTION_SETS[action_set]))
        return net

    @property
    def batch_size(self) -> int:
        """Agent steps in one update of one worker: ``rollout x envs_per_worker``."""
        return self.rollout * self.envs_per_worker

    def to_dict(self) -> dict:
        """The config as a JSON-able dict (``net`` nested, tuples as lists)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["net"] = self.net.to_dict()
        d["adam_betas"] = list(self.adam_betas)
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, d: dict) -> "A3CConfig":
        """Inverse of :meth:`to_dict`; ValueError on unknown keys."""
        if not isinstance(d, dict):
            raise ValueError(f"an A3C config must be a dict, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown A3CConfig keys: {sorted(unknown)}")
        d = dict(d)
        if isinstance(d.get("net"), dict):
            d["net"] = NavA3CConfig.from_dict(d["net"])
        return cls(**d)

    def env_kwargs(self, seed: int) -> dict:
        """The ``task_kwargs`` of :func:`mjnav.suite.load` for this config, seeded by ``seed``."""
        from mjnav.suite import nav_maze

        kwargs = {"map_set": self.map_set, "apple_prob": self.apple_prob,
                  "image_size": self.image_size, "random": int(seed), **self.task_kwargs}
        if nav_maze.STAGES[self.task].static_map:
            kwargs["map_id"] = self.map_id
        elif self.train_map_ids is not None:
            kwargs["train_map_ids"] = list(self.train_map_ids)
        return kwargs


# Named configs: A3CConfig fields over the defaults ("net" holds NavA3CConfig fields).
NAMED_CONFIGS: dict[str, dict] = {
    "mjnav": {},
    "paper": {
        "lr": 1e-4, "lr_schedule": "constant", "rollout": 20, "gae_lambda": 1.0, "reward_scale": 1.0,
        "entropy_coef": 1e-3,
        "depth1_coef": 33.0, "depth2_coef": 33.0, "loop_coef": 1.0, "envs_per_worker": 1,
        "net": {"reward_input_scale": 1.0, "velocity_input": False, "encoder_layer_norm": False},
    },
}


def named_config(name: str) -> dict:
    """The field overrides of the named config ``name`` (a fresh dict); ValueError if unknown."""
    if name not in NAMED_CONFIGS:
        raise ValueError(f"unknown config {name!r}; named configs: {', '.join(NAMED_CONFIGS)}")
    return json.loads(json.dumps(NAMED_CONFIGS[name]))


def make_env(config: A3CConfig, seed: int, gl_context=None):
    """The nav_maze environment of ``config``, its task's RandomState seeded by ``seed``.

    ``gl_context``: a :class:`mjnav.world.render.SharedContext` for environments stepped together.
    """
    from mjnav import suite

    kwargs = config.env_kwargs(seed)
    if gl_context is not None:
        kwargs["gl_context"] = gl_context
    return suite.load("nav_maze", config.task, kwargs)
