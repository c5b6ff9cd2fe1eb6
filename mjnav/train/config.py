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
from dataclasses import dataclass, field

from mjnav.agents.nav_a3c import NavA3CConfig, fit_to_specs
from mjnav.checks import as_json, check_bool, check_choice, check_fields, check_int, check_number
from mjnav.suite import TaskSpec
from mjnav.suite.nav_maze import STAGES

# config.json's layout: 2 since the task became one TaskSpec under "task"; version 1 (no
# "config_version" key) had the task's fields flat beside the learner's and is read as well.
CONFIG_VERSION = 2
# How the learning rate, the entropy cost and the novelty bonus change over a run
# (A3CConfig.lr_at, entropy_coef_at, novelty_bonus_at).
SCHEDULES = ("constant", "linear")
# Version 1's environment keys, and the TaskSpec field each became (the rest of the spec was in
# "task_kwargs").
_VERSION_1_TASK_KEYS = {"task": "stage", "map_set": "map_set", "map_id": "map_id",
                        "train_map_ids": "train_map_ids", "apple_prob": "apple_prob",
                        "image_size": "image_size"}


@dataclass
class A3CConfig:
    """Every setting of an A3C run; each comment gives the reason for its default.

    ``task`` is the :class:`~mjnav.suite.TaskSpec` the workers train on (a stage name is read
    as ``TaskSpec(stage)``, a dict as its ``to_dict()``).  ``net`` is the
    :class:`NavA3CConfig`; its image size and action count follow the task's observation and
    action specs (:func:`mjnav.agents.nav_a3c.fit_to_specs`).
    """

    # --- environment ----------------------------------------------------------------------------
    # The stage and its maps (default: stage 1 on Dhiman's first static map, 127) with the
    # paper's 84x84 RGB, 1200-step episodes and apples on 25% of the cells.
    task: TaskSpec = field(default_factory=TaskSpec)

    # --- length and parallelism -----------------------------------------------------------------
    total_steps: int = 2_000_000    # Agent steps summed over workers and their environments.
    workers: int = 2                # Worker processes: one per core of the 2-core machine class.
    # Environments each worker steps in lockstep, with one batched forward per step.  Speed,
    # measured by benchmarks/train_speed.py (2 workers, agent steps/s beside env-only in the same
    # run; benchmarks/results/train_speed.md): K=1 0.28-0.39 of env-only, K=4 0.51-0.60, K=8
    # 0.53-0.72, K=16 0.60-0.68; on the faster-rendering machine K=2 with 40-step rollouts 0.46
    # against K=8's 0.55.  Learning decides, through the rollout below: at a fixed batch of 80
    # samples (the size lr is set for) fewer environments mean longer rollouts, and K=2 x 40
    # steps beat K=8 x 10 on maps 127 (median of 3 seeds 102.7 against 91.7 at 1M steps) and 169
    # (65.0 against -0.1 at 2M) (benchmarks/results/learning/map127_stage1_rollout40.md,
    # map169_stage1_rollout40.md).  K=16 x 10 halved the updates per agent step and learned worse
    # (map127_stage1_k16.md).
    envs_per_worker: int = 2
    seed: int = 0                   # Model init, and with the worker index every worker's streams.

    # --- returns --------------------------------------------------------------------------------
    # Steps per environment per update (Mnih et al.: 5 on Atari, 20 for DMLab navigation).  A
    # goal's reward reaches at most this many steps back directly; beyond that, credit has to come
    # through the value bootstrap, which learns slowly where goals are rare (one every 3000-7500
    # agent steps on map 169 early on).  40 is about half the 70-step shortest trip on maps 127 and
    # 169: with 10 (and 8 environments) map 169 was never learned, with 40 (and 2) it was
    # (benchmarks/results/learning/map169_stage1_rollout40.md).
    rollout: int = 40
    # Updates per rollout: the K environments' rollout is learned in this many updates of
    # K / update_groups environments each, one after another, each at the shared weights as they
    # are then (a later group's actions lag its gradient by the updates before it).  It lets a
    # worker act at batch K while learning at the batch of K / update_groups environments: K=8 in
    # 4 groups updates as often per agent step as K=2 (80 samples of 40-step rollouts) with
    # a batch-8 acting forward, which costs a third of batch 2's per sample
    # (benchmarks/update_cost.py; speed in benchmarks/results/train_speed.md).  1: every update
    # is on-policy (A3C's own shape).
    update_groups: int = 1
    # Correct a later group's returns and advantages for that lag with V-trace's truncated
    # importance weights min(1, pi / mu) (Espeholt et al. 2018; on-policy updates have weights of
    # 1); progress.csv logs their mean (rho) either way.  Off: on map 169 with 16 environments in
    # 8 groups it learned more slowly than without (39.2 against 52.5 reward at 2M, one seed;
    # benchmarks/results/learning/map169_stage1_groups16x8_vtrace_lr15.md): weights of ~0.97 per
    # step cut a 40-step trace to ~0.3, and with it the long rollout's reach back from a goal.
    vtrace: bool = False
    gamma: float = 0.99             # Mnih et al.
    # Plain n-step returns (lambda = 1, Mnih et al.'s A3C) over the 40-step rollout: the
    # rollout-40 runs above used them.  GAE(0.95) (Schulman et al. 2016; one flag) weighs a
    # reward 20 steps back by ~0.3 and so shortens the reach the long rollout buys; it was the
    # default with 10-step rollouts.
    gae_lambda: float = 1.0
    # Rewards are multiplied by this in the returns (not in the env): a goal's +10 becomes 1, so
    # value targets stay O(1) and the entropy cost below has the meaning it has on Atari, where
    # rewards are clipped to [-1, 1].
    reward_scale: float = 0.1
    # The wall penalty's weight in the returns, relative to the environment's -0.2 per step
    # touching a wall (the environment's reward, which the evaluation scores, is unchanged; 0
    # trains on goals and apples only).  Over their first 100k steps, training episodes averaged
    # -11 to -15 reward and 0.03-0.05 goals (maps 169 and 127), so the wall penalty is a dense
    # cost a policy learns to avoid long before it finds a goal (on map 169, entropy cost 0.001,
    # the policy that lost the goal stayed inside 4-12 cells in 13 of 20 evaluated episodes).
    # Measured, 0 did not help: map 127, seed 0, 1M steps, 96.5 against 94.1 with the penalty,
    # the early policy leaning on walls instead (benchmarks/results/learning/map127_stage1_wall0.md);
    # map 169 was learned by the longer rollout below with the penalty.  So the paper's 1.
    wall_penalty_weight: float = 1.0
    # A reward in the environment's units (goal 10, apple 1), in the returns only, for each step
    # into a maze cell the agent has not entered on its current trip (since the episode began or
    # it last respawned): a count-based exploration bonus (mjnav/train/novelty.py).  Measured,
    # fading to 0 (the schedule below before 2026-12-21), against 0 on the same seeds
    # (benchmarks/results/learning/): map 127 at 1M, median of 3 115.3 against 102.7, every
    # seed higher (map127_stage1_novelty05.md); map 246 at 1M, 1.02 of
    # the oracle's goals against 0.73 (map246_stage1_novelty05_1M.md); map 169 at 2M, 155.7
    # against 65.0 on the same seed (a second seed 122.7: map169_stage1_defaults.md), and with
    # lr 1.5e-3 a median of 2 189.2 against 77.1 (map169_stage1_lr15_novelty05.md); maps 336
    # and 445 (goals 20-22 cells away) at 1M, 0.12 and 0.26 against 0.02 and 0.11.  Halved to
    # 0.25 and held, fewer goals at 1M on maps 507 and 192, 0.15 and 0.07 against 0.22 and 0.17
    # on the same seed (map507_stage1_nov025_1M.md, map192_stage1_nov025_1M.md).  The paper has
    # none (0).
    novelty_bonus: float = 0.5
    # "constant" keeps the bonus for the whole run; "linear" fades it to 0 at total_steps, so a
    # run ends on the task's own reward.  Measured, held against fading on the same seeds
    # (benchmarks/results/learning/stage1_novelty_schedule_by_map.md): map 127 at 1M, 149.0,
    # 124.6, 125.5 against 113.7, 124.1, 115.3; map 169 at 2M, 121.7, 142.3, 179.4 against
    # 155.7, 122.7; map 246 at 1M, 1.04 of the oracle's goals against 1.02; with goals 18-22
    # cells away, more goals at 1M: map 192 0.17 and 0.11, 336 0.23 and 0.30, 445 0.56 and 0.46
    # against 0.11, 0.12 and 0.26; map 742 (open rooms) 0.24 against 0.18; map 220 0.35
    # against 0.17.  One map went the other way by median: map 507 at 1M, 0.22 and 0.29
    # against 0.56 and 0.24 (map507_stage1_fading_s1_1M.md).  The same file lists every run
    # held for 2M steps, by map and seed.
    novelty_schedule: str = "constant"

    # --- loss weights ---------------------------------------------------------------------------
    value_coef: float = 0.5         # ikostrikov/pytorch-a3c and DeepMind's baseline cost 0.5.
    # Against goals worth 1 (reward_scale): IMPALA's DMLab entropy cost, 0.0033 with rewards
    # clipped to [-1, 1] (Espeholt et al. 2018), i.e. ~30x the paper's 1e-3 on raw +10 rewards,
    # which let the policy entropy fall from 1.39 to 0.32 nats by 452k steps
    # (benchmarks/results/learning/map127_static_progress.csv) before the goal was found on most
    # maps.  0.01 with scaled rewards (Atari's, against dense rewards) kept the policy uniform:
    # entropy still 1.356 of 1.386 nats after 96k steps, no goal found.  0.001 on map 169 found
    # the goal about once per episode from 200k to 640k steps, then lost it: no goals at 2M
    # (benchmarks/results/learning/map169_stage1_entropy001.md).
    entropy_coef: float = 0.003
    # "linear": the entropy cost falls with the steps, to 0 at total_steps, like the learning
    # rate; "constant" keeps it.  With the constant cost the policy's entropy settles near 0.45
    # nats from 450k steps on map 127 (map127_stage1_3seeds_seed*_progress.csv).  Annealed
    # (seed 0, 1M steps) it ended at 0.38 and the usual trip to the goal got shorter, but as many
    # trips were lost: evaluated reward 94.3 against 94.1 (benchmarks/results/learning/
    # map127_trips.md), so the default stays constant.
    entropy_schedule: str = "constant"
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
        if isinstance(self.task, str):
            self.task = TaskSpec(stage=self.task)
        elif isinstance(self.task, dict):
            self.task = TaskSpec.from_dict(self.task)
        elif not isinstance(self.task, TaskSpec):
            raise ValueError(f"task must be a mjnav.suite.TaskSpec, a stage name or a TaskSpec "
                             f"dict, got {type(self.task).__name__}")
        for name, low in (("total_steps", 1), ("workers", 1), ("envs_per_worker", 1), ("seed", 0),
                          ("rollout", 1), ("update_groups", 1), ("eval_episodes", 0),
                          ("max_worker_restarts", 0)):
            setattr(self, name, check_int(name, getattr(self, name), low))
        if self.envs_per_worker % self.update_groups:
            raise ValueError(f"update_groups must divide envs_per_worker ({self.envs_per_worker}), "
                             f"got {self.update_groups}")
        for name in ("lr", "eps", "max_grad_norm", "log_interval_s", "checkpoint_interval_s",
                     "stall_timeout_s", "reward_scale"):
            setattr(self, name, check_number(name, getattr(self, name), 0.0, low_open=True))
        for name in ("value_coef", "entropy_coef", "depth1_coef", "depth2_coef", "loop_coef",
                     "wall_penalty_weight", "novelty_bonus"):
            setattr(self, name, check_number(name, getattr(self, name), 0.0))
        self.gamma = check_number("gamma", self.gamma, 0.0, 1.0, low_open=True)
        self.gae_lambda = check_number("gae_lambda", self.gae_lambda, 0.0, 1.0)  # 1: plain n-step returns.
        self.rmsprop_alpha = check_number("rmsprop_alpha", self.rmsprop_alpha, 0.0, 1.0, low_open=True)
        if self.rmsprop_alpha == 1:
            raise ValueError("rmsprop_alpha must be below 1 (1 never updates the squared-gradient average)")
        betas = tuple(self.adam_betas)
        if len(betas) != 2:
            raise ValueError(f"adam_betas must be two numbers in [0, 1), got {self.adam_betas!r}")
        self.adam_betas = tuple(check_number(f"adam_betas[{i}]", b, 0.0, 1.0) for i, b in enumerate(betas))
        if 1.0 in self.adam_betas:
            raise ValueError(f"adam_betas must be two numbers in [0, 1), got {betas!r}")
        check_choice("optimizer", self.optimizer, ("adam", "rmsprop"))
        check_choice("lr_schedule", self.lr_schedule, SCHEDULES)
        check_choice("entropy_schedule", self.entropy_schedule, SCHEDULES)
        check_choice("novelty_schedule", self.novelty_schedule, SCHEDULES)
        self.eval_greedy = check_bool("eval_greedy", self.eval_greedy)
        self.vtrace = check_bool("vtrace", self.vtrace)
        if isinstance(self.net, dict):
            self.net = NavA3CConfig.from_dict(self.net)
        if not isinstance(self.net, NavA3CConfig):
            raise ValueError(f"net must be a NavA3CConfig or its dict, got {type(self.net).__name__}")
        self.net = fit_to_specs(self.net, self.task.observation_spec(), self.task.action_spec())

    def lr_at(self, step: int) -> float:
        """The learning rate after ``step`` agent steps, per ``lr_schedule``."""
        return self.lr * _schedule_factor(self.lr_schedule, step, self.total_steps)

    def entropy_coef_at(self, step: int) -> float:
        """The entropy cost after ``step`` agent steps, per ``entropy_schedule``."""
        return self.entropy_coef * _schedule_factor(self.entropy_schedule, step, self.total_steps)

    def novelty_bonus_at(self, step: int) -> float:
        """The novelty bonus after ``step`` agent steps, per ``novelty_schedule``."""
        return self.novelty_bonus * _schedule_factor(self.novelty_schedule, step, self.total_steps)

    @property
    def batch_size(self) -> int:
        """Agent steps in one update of one worker: ``rollout x envs_per_worker / update_groups``."""
        return self.rollout * self.envs_per_worker // self.update_groups

    def to_dict(self) -> dict:
        """The config as config.json stores it: ``task`` and ``net`` nested, tuples as lists."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["task"] = self.task.to_dict()
        d["net"] = self.net.to_dict()
        return {"config_version": CONFIG_VERSION, **as_json("A3CConfig", d)}

    @classmethod
    def from_dict(cls, d: dict) -> "A3CConfig":
        """Inverse of :meth:`to_dict`, also for version-1 config.json files; unknown keys are refused."""
        if not isinstance(d, dict):
            raise ValueError(f"an A3C config must be a dict, got {type(d).__name__}")
        d = dict(d)
        saved = "config_version" in d  # Written by to_dict; a dict of overrides has no version.
        version = d.pop("config_version", 1)
        if version == 1 and not isinstance(d.get("task"), dict):
            d = _from_version_1(d)
        elif version not in (1, CONFIG_VERSION):
            raise ValueError(f"config_version {version!r} is not one this mjnav reads "
                             f"(1 or {CONFIG_VERSION}); a newer mjnav wrote it")
        elif saved:
            d.setdefault("novelty_bonus", 0.0)  # Version-2 files from before the bonus ran without it.
        check_fields("A3CConfig keys", d, (f.name for f in dataclasses.fields(cls)))
        return cls(**d)


def _schedule_factor(schedule: str, step: int, total_steps: int) -> float:
    """1 for "constant"; for "linear", ``1 - step / total_steps``, never below 0."""
    if schedule == "constant":
        return 1.0
    return max(0.0, 1.0 - step / total_steps)


def _from_version_1(d: dict) -> dict:
    """A version-1 config dict (task fields flat, the rest in ``task_kwargs``) in version 2's layout."""
    d = dict(d)
    # Version 1 predates the learning-rate schedule and the novelty bonus: its runs had neither.
    d.setdefault("lr_schedule", "constant")
    d.setdefault("novelty_bonus", 0.0)
    spec = dict(d.pop("task_kwargs", None) or {})
    for old, new in _VERSION_1_TASK_KEYS.items():
        if old in d:
            spec[new] = d.pop(old)
    stage = spec.get("stage", TaskSpec.stage)
    # Version 1 kept map_id (127 by default) on the random-map stage, which ignored it.
    if stage in STAGES and not STAGES[stage].static_map:
        spec.pop("map_id", None)
    if spec.get("maze") is not None:
        spec.pop("map_id", None)
    d["task"] = spec
    return d


# Named configs: A3CConfig fields over the defaults ("net" holds NavA3CConfig fields).
NAMED_CONFIGS: dict[str, dict] = {
    "mjnav": {},
    "paper": {
        "lr": 1e-4, "lr_schedule": "constant", "rollout": 20, "gae_lambda": 1.0, "reward_scale": 1.0,
        "entropy_coef": 1e-3, "entropy_schedule": "constant", "novelty_bonus": 0.0,
        "depth1_coef": 33.0, "depth2_coef": 33.0, "loop_coef": 1.0, "envs_per_worker": 1,
        "net": {"reward_input_scale": 1.0, "velocity_input": False, "encoder_layer_norm": False},
    },
}


def named_config(name: str) -> dict:
    """The field overrides of the named config ``name`` (a fresh dict); ValueError if unknown."""
    if name not in NAMED_CONFIGS:
        raise ValueError(f"unknown config {name!r}; named configs: {', '.join(NAMED_CONFIGS)}")
    return json.loads(json.dumps(NAMED_CONFIGS[name]))
