"""Batched acting: one worker steps K environments in lockstep with one batched forward per step.

:class:`BatchedActor` holds the K environments' current timesteps, their LSTM state and the
running episodes' statistics between rollouts; :meth:`BatchedActor.collect` acts ``T`` steps in
all K and returns a :class:`Rollout`, the (T, K) arrays the learner needs.  Batching the acting
forward is where the speed comes from: per sample it costs ~0.28 ms at batch 16 against
1.05-1.78 ms at batch 1 (``MEASURED.md``'s trainer profile).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mjnav.agents.nav_a3c import (LoopClosureTracker, NavA3C, State, action_log_probs, choose_actions,
                                  policy_step, velocity_features)
from mjnav.train.novelty import CellVisits


# The running episodes' statistics, one record per environment; a finished episode's record is
# what :class:`BatchedActor` reports for it.
EPISODE_STATS = np.dtype([("reward", np.float64), ("goals", np.int64), ("wall_steps", np.int64),
                          ("novel_cells", np.int64), ("length", np.int64)])


@dataclass
class Rollout:
    """K environments' rollout of T steps, plus the observation after it (index T) for the bootstrap.

    Per observation, shape (T + 1, K, ...): ``rgb``, ``depth`` (metres; the learner turns a
    whole rollout into depth classes in one call), ``prev_action``, ``prev_reward``,
    ``velocity`` (network features; zeros unless the model takes them), ``first`` (the step starts an episode: the learner's
    done_mask) and ``loop`` (loop-closure labels).  Per step, (T, K): ``actions``, ``rewards``
    (raw), ``walls`` (the agent touched a wall in this step), ``novel`` (it entered a maze cell
    new to its trip: :class:`mjnav.train.novelty.CellVisits`), ``ended`` (the episode ended at
    this step), ``final_values`` (where ended: the env's discount x V(final observation), the
    time-limit bootstrap; 0 for a true terminal).
    ``state0``: the LSTM state before step 0, each (K, hidden).
    """

    rgb: np.ndarray
    depth: np.ndarray
    prev_action: np.ndarray
    prev_reward: np.ndarray
    velocity: np.ndarray
    first: np.ndarray
    loop: np.ndarray
    actions: np.ndarray
    behaviour_logp: np.ndarray
    rewards: np.ndarray
    walls: np.ndarray
    novel: np.ndarray
    ended: np.ndarray
    final_values: np.ndarray
    state0: State

    @classmethod
    def empty(cls, T: int, K: int, image_size: int, state0: State) -> "Rollout":
        """Zeroed arrays for a rollout of ``T`` steps in ``K`` environments."""
        n = image_size
        return cls(rgb=np.zeros((T + 1, K, n, n, 3), np.uint8), depth=np.zeros((T + 1, K, n, n), np.float32),
                   prev_action=np.zeros((T + 1, K), np.int64), prev_reward=np.zeros((T + 1, K), np.float32),
                   velocity=np.zeros((T + 1, K, 3), np.float32), first=np.zeros((T + 1, K), bool),
                   loop=np.zeros((T + 1, K), np.float32), actions=np.zeros((T, K), np.int64),
                   behaviour_logp=np.zeros((T, K), np.float32),
                   rewards=np.zeros((T, K), np.float64), walls=np.zeros((T, K), bool),
                   novel=np.zeros((T, K), bool), ended=np.zeros((T, K), bool),
                   final_values=np.zeros((T, K), np.float64), state0=state0)

    @property
    def steps(self) -> int:
        """Agent steps in the rollout: T x K."""
        return self.actions.size

    def split(self, groups: int) -> list["Rollout"]:
        """The rollout as ``groups`` rollouts of K / ``groups`` environments each, in order.

        Each environment's columns (and its row of ``state0``) go whole to one group, so a
        group is the rollout those environments alone would have given.  ``groups`` must
        divide K.
        """
        K = self.actions.shape[1]
        if groups < 1 or K % groups:
            raise ValueError(f"cannot split a rollout of {K} environments into {groups} groups; "
                             f"groups must divide {K}")
        n = K // groups
        parts = []
        for g in range(groups):
            cols = slice(g * n, (g + 1) * n)
            fields = {f: np.ascontiguousarray(getattr(self, f)[:, cols])
                      for f in self.__dataclass_fields__ if f != "state0"}
            parts.append(Rollout(**fields, state0=tuple(s[cols].contiguous() for s in self.state0)))
        return parts


class BatchedActor:
    """A worker's K environments between rollouts, acted on by one model.

    Finished episodes pile up in ``episodes`` as dicts of :data:`EPISODE_STATS`' fields
    (``wall_steps``: steps spent touching a wall; ``novel_cells``: steps that entered a cell new
    to their trip, the steps a novelty bonus pays).  The model must be synced with the shared
    weights before each :meth:`collect`.
    """

    def __init__(self, envs, model: NavA3C, rng: np.random.Generator):
        """Resets every environment in ``envs`` and starts their episodes."""
        self.envs, self.model, self.rng = list(envs), model, rng
        self.cfg = model.config
        K = len(self.envs)
        self.loop = LoopClosureTracker(self.cfg, K)
        self.state = model.initial_state(K)
        self.timesteps = [env.reset() for env in self.envs]
        self.running = np.zeros(K, EPISODE_STATS)
        self.episodes: list[dict] = []
        self._loop_label = self.loop.add(self._positions())
        self.visits = CellVisits(self._positions())

    def _positions(self) -> np.ndarray:
        return np.stack([ts.observation["position"] for ts in self.timesteps])

    def _record(self, ro: Rollout, t: int) -> None:
        """Writes the K current observations into row ``t`` of ``ro``."""
        for k, ts in enumerate(self.timesteps):
            obs = ts.observation
            ro.rgb[t, k] = obs["rgb"]
            ro.depth[t, k] = obs["depth"]
            ro.prev_action[t, k] = obs["prev_action"]
            ro.prev_reward[t, k] = obs["prev_reward"]
            ro.first[t, k] = ts.first()
        if self.cfg.velocity_input:  # Only models with the input read it.
            ro.velocity[t] = velocity_features([ts.observation["velocity"] for ts in self.timesteps])
        ro.loop[t] = self._loop_label

    def _velocity(self, ro: Rollout, t: int, rows=slice(None)):
        return ro.velocity[t, rows] if self.cfg.velocity_input else None

    def collect(self, T: int) -> Rollout:
        """Acts ``T`` steps in every environment (crossing episode ends); returns the rollout."""
        K = len(self.envs)
        ro = Rollout.empty(T, K, self.cfg.image_size, tuple(s.clone() for s in self.state))
        model = self.model
        with torch.no_grad():
            for t in range(T):
                self._record(ro, t)
                logits, _, self.state = policy_step(model, ro.rgb[t], ro.prev_action[t], ro.prev_reward[t],
                                                    self.state, self._velocity(ro, t))
                actions = choose_actions(logits, self.rng)
                ro.actions[t] = actions
                ro.behaviour_logp[t] = action_log_probs(logits, actions)
                respawned = np.zeros(K, bool)
                for k, env in enumerate(self.envs):
                    ts = env.step(np.int32(actions[k]))
                    self.timesteps[k] = ts
                    ro.rewards[t, k] = ts.reward
                    events = env.task.last_events
                    self.running["goals"][k] += int(events.goal)
                    ro.walls[t, k] = events.wall
                    respawned[k] = events.respawn_position is not None
                    ro.ended[t, k] = ts.last()
                positions = self._positions()
                ro.novel[t] = self.visits.add(positions, respawned)
                self.running["reward"] += ro.rewards[t]
                self.running["wall_steps"] += ro.walls[t]
                self.running["novel_cells"] += ro.novel[t]
                self.running["length"] += 1
                if ro.ended[t].any():  # Restarted episodes begin at their new spawn.
                    self._end_episodes(ro, t, np.flatnonzero(ro.ended[t]))
                    positions = self._positions()
                self._loop_label = self.loop.add(positions, respawned)
            self._record(ro, T)
        return ro

    def _end_episodes(self, ro: Rollout, t: int, rows: np.ndarray) -> None:
        """Bootstraps time limits from V(final observation), records and restarts episodes ``rows``."""
        finals = [self.timesteps[k] for k in rows]
        discounts = np.array([float(ts.discount if ts.discount is not None else 0.0) for ts in finals])
        if np.any(discounts > 0):  # A time limit, not a terminal: bootstrap from V(final obs).
            obs = [ts.observation for ts in finals]
            rgb = np.stack([o["rgb"] for o in obs])
            prev_action = np.array([o["prev_action"] for o in obs])
            prev_reward = np.array([o["prev_reward"] for o in obs], np.float32)
            velocity = velocity_features(np.stack([o["velocity"] for o in obs])) \
                if self.cfg.velocity_input else None
            state = tuple(s[rows] for s in self.state)
            _, value, _ = policy_step(self.model, rgb, prev_action, prev_reward, state, velocity)
            ro.final_values[t, rows] = discounts * value.double().numpy()
        for k in rows:
            self.episodes.append({name: self.running[name][k].item() for name in EPISODE_STATS.names})
            self.timesteps[k] = self.envs[k].reset()
        self.running[rows] = 0
        keep = torch.ones(len(self.envs), 1)
        keep[torch.as_tensor(rows)] = 0.0
        self.state = tuple(s * keep for s in self.state)
        self.loop.reset(rows)
        self.visits.restart(rows, self._positions()[rows])

    def pop_episodes(self) -> list[dict]:
        """The episodes finished since the last call."""
        done, self.episodes = self.episodes, []
        return done
