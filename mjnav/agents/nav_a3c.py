"""NavA3C with the D1, D2 and L auxiliary tasks (Mirowski et al. 2017; Dhiman et al. 2018).

One file, readable top to bottom:

1. :class:`NavA3CConfig`: every choice the papers leave open, with its reason.
2. :class:`NavA3C`: the network.  ``forward`` runs time-major sequences ``(T, B, ...)`` through
   ``nn.LSTM`` (the learner's fast path, with per-step episode resets); ``step`` acts one step
   with the same weights.
3. Acting: :func:`policy_step` (a batch of agents, one fast LSTM-cell step) and
   :func:`choose_actions`.
4. The auxiliary targets, as pure numpy: :func:`depth_targets` (a batch of depth images at once),
   :func:`loop_closure_labels` for an episode and :class:`LoopClosureTracker` step by step for a
   batch (and :func:`quantile_bin_edges` to refit the depth bins to data).
5. The losses: :func:`n_step_returns` (numpy) and :func:`a3c_losses` (torch, one scalar per term;
   the trainer weighs them).

Network (``e`` is the encoder output, ``r`` the previous reward x ``reward_input_scale``, ``a``
the previous action, ``v`` the optional egocentric velocity)::

    rgb (84x84x3 uint8) -> /255 -> conv 16 8x8 s4 -> ReLU -> conv 32 4x4 s2 -> ReLU -> fc 256
        -> [LayerNorm] -> ReLU = e
    LSTM1 (256) <- [e, r]                     -> D1 depth head (from LSTM1's output by default)
    LSTM2 (64)  <- [e, LSTM1, one_hot(a), v]  -> policy logits, value, D2 depth head, L loop head

The recurrent state is the tuple ``(h1, c1, h2, c2)`` of ``(B, hidden)`` tensors.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from mjnav.checks import check_bool, check_choice, check_number
from mjnav.world.geometry import GEOMETRY

State = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


# ----------------------------------------------------------------------------------------------
# 1. Configuration
# ----------------------------------------------------------------------------------------------

def depth_crop_for(image_size: int, grid: tuple[int, int] = (4, 16)) -> tuple[int, int, int, int]:
    """NavA3C's depth crop scaled to ``image_size``: (32, 52, 2, 82) at 84, (12, 20, 0, 32) at 32.

    Rows: about 20/84 of the image, centred on the horizon (the camera is level), a multiple of
    the grid's rows.  Columns: the widest central multiple of the grid's columns.
    """
    rows, cols = grid
    height = max(rows, int(round(image_size * 20 / 84 / rows)) * rows)
    width = (image_size // cols) * cols
    if width == 0 or height > image_size:
        raise ValueError(f"image_size={image_size} is too small for a {rows}x{cols} depth grid")
    r0, c0 = (image_size - height) // 2, (image_size - width) // 2
    return (r0, r0 + height, c0, c0 + width)


@dataclass
class NavA3CConfig:
    """Architecture, auxiliary-task and loss settings of NavA3C (+D1 +D2 +L).

    Each field's comment gives its reason: a paper, or why we chose it where the papers are
    silent.  "Mirowski" is Mirowski et al. 2017, "Learning to Navigate in Complex
    Environments"; "Dhiman" is Dhiman et al. 2018, "A Critical Investigation of Deep RL for
    Navigation", which uses Mirowski's NavA3C+D1D2L.  Ablations are one flag each.
    """

    # --- architecture -------------------------------------------------------------------------
    image_size: int = 84            # Mirowski/Dhiman: 84x84 RGB observations.
    conv1_channels: int = 16        # Mirowski: the A3C encoder of Mnih et al. 2016,
    conv1_kernel: int = 8           #   conv 16 8x8 stride 4 ...
    conv1_stride: int = 4
    conv2_channels: int = 32        #   ... conv 32 4x4 stride 2 ...
    conv2_kernel: int = 4
    conv2_stride: int = 2
    fc_size: int = 256              #   ... fc 256.
    lstm1_size: int = 256           # Mirowski NavA3C: the first LSTM has 256 units (reward input).
    lstm2_size: int = 64            # Mirowski NavA3C: the second LSTM has 64 units (action input).
    num_actions: int = 4            # "paper4": forward, backward, turn left, turn right.

    # --- auxiliary heads (each flag is one ablation) -----------------------------------------
    depth1: bool = True             # D1: depth classification from the lower pathway.
    depth2: bool = True             # D2: depth classification from LSTM2's output.
    loop_closure: bool = True       # L: loop-closure classification from LSTM2's output.
    # Where D1 reads from.  "lstm1" is this project's spec.  Mirowski's Fig. 8 caption writes the
    # two depth predictions as g_d(f_t) and g'_d(h_t), i.e. D1 on the encoder features f_t, so
    # "encoder" is the paper-literal alternative; one flag to compare.
    depth1_input: str = "lstm1"
    # Hidden units of each auxiliary head's one-hidden-layer MLP (0: a linear head).  Our reading
    # of Mirowski's appendix is a 128-unit hidden layer for the depth and loop-closure heads (not
    # re-verified against the text); it also keeps the auxiliary heads from sharing the policy
    # head's final linear map.
    aux_hidden: int = 128
    # LayerNorm (Ba et al. 2016) on the encoder's fc output, before its ReLU: not in Mirowski's or
    # Dhiman's network.  Without it the features grew until LSTM1 saturated: on map 127 with Adam
    # the encoder output's mean rose from 0.27 to 2.1-12.5 within 44-77k steps and 69-98% of
    # LSTM1's gate pre-activations passed |3|, so gradients into the encoder fell to ~1e-8 and
    # the policy stopped learning (three runs, lr 3e-4 to 1e-3, batches of 80-160).
    encoder_layer_norm: bool = True

    # --- depth targets ------------------------------------------------------------------------
    # Mirowski: predict a 4x16 low-resolution depth map, cropped to the image's central band,
    # each cell classified into 8 bins (so 64 cells x 8 classes).
    depth_grid: tuple[int, int] = (4, 16)
    # Crop of the depth image as (row0, row1, col0, col1), half-open; None: depth_crop_for()'s
    # rule, (32, 52, 2, 82) at 84x84.  Rows 32:52 are the 20 rows centred on the horizon (row 42
    # for a level camera), where the image sees walls, not floor or ceiling; cols 2:82 are the
    # central 80 columns (84 is not a multiple of 16).  20x80 splits into 4x16 blocks of 5x5
    # pixels; each cell's depth is its block's median (robust where a block straddles a wall
    # edge: 13% of blocks span a >1.5x depth ratio in mjnav mazes).
    depth_crop: tuple[int, int, int, int] | None = None
    depth_bins: int = 8             # Mirowski: 8 depth classes.
    # Bin edges in metres (depth_bins - 1 interior edges; bin k is [edge[k-1], edge[k]) with
    # bin 0 open below and the last bin open above).  Mirowski applied a power (x^10)
    # nonlinearity to DeepMind Lab's normalised depth and cut that into 8 uniform bins, i.e.
    # non-uniform bins in distance; DMLab's depth encoding is not metric, so those edges do not
    # transfer.  Ours are geometric, 0.3 m x sqrt(2)^k (rounded): constant relative resolution,
    # fine near walls, and close to the octiles of real cell depths, so no class is rare.
    # Measured by benchmarks/depth_bins.py (benchmarks/results/depth_bins.md): 5-22% per class.
    # A trained agent sees longer corridors more often; refit with quantile_bin_edges() if the
    # classes skew.
    depth_bin_edges: tuple[float, ...] = (0.3, 0.42, 0.6, 0.85, 1.2, 1.7, 2.4)
    # Non-finite depth (no hit) counts as this far: the environment's view distance (~15 m).
    max_depth: float = 15.0

    # --- loop-closure labels ------------------------------------------------------------------
    # Mirowski: label 1 when the agent is within eta1 of a place it visited earlier, having
    # moved farther than eta2 from that place in between (so lingering is not a loop).
    loop_eta1: float = 0.5          # ~ half a 1 m maze cell: "the same place".
    loop_eta2: float = 1.5          # > one cell away: it really left (and eta2 > eta1 + step).
    # Minimum t - s (steps).  The eta2 condition already forces a path of >= 2*eta2 - eta1 =
    # 2.5 m (~14 forward steps of 0.176 m) between s and t, so 1 (s strictly earlier) suffices;
    # raise it to also ignore short loops in time.
    loop_min_gap: int = 1
    # Maximum t - s (steps), or None for the whole episode (the definition above).  Over a
    # 1200-step episode in a 9x9 maze a wall-avoiding random walk is labelled 1 on 70-94% of
    # steps, so the positives are the majority; a window (summaries of Mirowski speak of loops
    # "within a local trajectory"; unverified) makes the label rarer and more about recent path
    # integration.
    loop_max_gap: int | None = None

    # Loop labels ignore what came before a respawn: the goal's teleport is no path the agent
    # walked, and counting it labels nearly every step positive.  Measured on one 1200-step
    # episode of map 127 (positive fraction counting the teleport -> forgetting it): the oracle,
    # static goal, 17 respawns: 0.94 -> 0.00; the explorer, random goal and spawn, 27 respawns:
    # 0.74 -> 0.04.  After a respawn the label only looks at places visited since.
    loop_reset_on_respawn: bool = True

    # --- inputs -------------------------------------------------------------------------------
    # The previous reward enters LSTM1 times this.  Raw rewards are +10 for a goal, so 0.1 puts
    # a goal at 1, the scale of the other inputs (ReLU features, one-hot actions); 1.0 is the
    # raw reward of Mirowski's and Dhiman's network.
    reward_input_scale: float = 0.1
    # Mirowski et al. feed the agent-relative velocity to LSTM2 ("+v"); the paper's NavA3C+D1D2L
    # does not, so off by default.  Given as (forward, leftward, yaw rate) divided by the
    # agent's top speeds, so each is in [-1, 1].
    velocity_input: bool = False

    def __post_init__(self):
        smallest = self.conv1_kernel + (self.conv2_kernel - 1) * self.conv1_stride
        if self.image_size < smallest:  # conv2 needs conv1's output to span its kernel.
            raise ValueError(f"image_size={self.image_size} is too small for NavA3C's encoder "
                             f"(conv {self.conv1_kernel}/{self.conv1_stride} then "
                             f"{self.conv2_kernel}/{self.conv2_stride}); at least {smallest}")
        self.depth_grid = tuple(int(v) for v in self.depth_grid)
        if self.depth_crop is None:
            self.depth_crop = depth_crop_for(self.image_size, self.depth_grid)
        self.depth_crop = tuple(int(v) for v in self.depth_crop)
        self.depth_bin_edges = tuple(float(v) for v in self.depth_bin_edges)
        check_choice("depth1_input", self.depth1_input, ("lstm1", "encoder"))
        if len(self.depth_grid) != 2 or len(self.depth_crop) != 4:
            raise ValueError("depth_grid is (rows, cols) and depth_crop is (row0, row1, col0, col1)")
        r0, r1, c0, c1 = self.depth_crop
        rows, cols = self.depth_grid
        if not (0 <= r0 < r1 <= self.image_size and 0 <= c0 < c1 <= self.image_size):
            raise ValueError(f"depth_crop {self.depth_crop} is not inside a {self.image_size} image")
        if (r1 - r0) % rows or (c1 - c0) % cols:
            raise ValueError(f"depth_crop {self.depth_crop} does not split into {rows}x{cols} blocks")
        edges = np.asarray(self.depth_bin_edges)
        if len(edges) != self.depth_bins - 1 or np.any(np.diff(edges) <= 0):
            raise ValueError(f"depth_bin_edges needs {self.depth_bins - 1} increasing edges")
        if not 0 < self.loop_eta1 < self.loop_eta2:
            raise ValueError("loop closure needs 0 < loop_eta1 < loop_eta2")
        if self.loop_min_gap < 1:
            raise ValueError("loop_min_gap must be >= 1 (an earlier step)")
        if self.loop_max_gap is not None and self.loop_max_gap < self.loop_min_gap:
            raise ValueError("loop_max_gap must be None or >= loop_min_gap")
        self.reward_input_scale = check_number("reward_input_scale", self.reward_input_scale, -math.inf)
        for name in ("depth1", "depth2", "loop_closure", "loop_reset_on_respawn", "velocity_input",
                     "encoder_layer_norm"):
            setattr(self, name, check_bool(name, getattr(self, name)))

    @property
    def velocity_size(self) -> int:
        """Width of the velocity input of LSTM2 (3, or 0 when off)."""
        return 3 if self.velocity_input else 0

    @property
    def depth_cells(self) -> int:
        """Number of depth cells predicted per step (4 x 16 = 64)."""
        return self.depth_grid[0] * self.depth_grid[1]

    def to_dict(self) -> dict:
        """The config as a plain JSON-able dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "NavA3CConfig":
        """Inverse of :meth:`to_dict`; raises ValueError on unknown keys."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown NavA3CConfig keys: {sorted(unknown)}")
        return cls(**d)


def fit_to_specs(config: NavA3CConfig, observation_spec: dict, action_spec) -> NavA3CConfig:
    """``config`` with the image size and action count of an environment's specs.

    Pass ``env.observation_spec()`` and ``env.action_spec()`` (or a
    :class:`~mjnav.suite.TaskSpec`'s, which are the same without building the environment).
    A depth crop that follows :func:`depth_crop_for`'s rule for the old size follows it for the
    new one; a hand-set crop is kept (and checked against the new size).
    """
    rgb = observation_spec["rgb"].shape
    if len(rgb) != 3 or rgb[0] != rgb[1] or rgb[2] != 3:
        raise ValueError(f"NavA3C needs square RGB observations, got an rgb spec of shape {rgb}")
    image_size, num_actions = int(rgb[0]), int(action_spec.num_values)
    if (image_size, num_actions) == (config.image_size, config.num_actions):
        return config
    crop = config.depth_crop
    if crop == depth_crop_for(config.image_size, config.depth_grid):
        crop = depth_crop_for(image_size, config.depth_grid)
    return dataclasses.replace(config, image_size=image_size, num_actions=num_actions, depth_crop=crop)


# ----------------------------------------------------------------------------------------------
# 2. Network
# ----------------------------------------------------------------------------------------------

def layer_init(layer: nn.Module, std: float = math.sqrt(2), bias: float = 0.0) -> nn.Module:
    """Orthogonal weights with gain ``std`` and constant bias (the cleanrl convention)."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


def aux_head(in_size: int, out_size: int, hidden: int) -> nn.Module:
    """An auxiliary head: ``in -> hidden -> ReLU -> out``, or a linear map when ``hidden`` is 0."""
    if hidden <= 0:
        return layer_init(nn.Linear(in_size, out_size), std=0.01)
    return nn.Sequential(layer_init(nn.Linear(in_size, hidden)), nn.ReLU(),
                         layer_init(nn.Linear(hidden, out_size), std=0.01))


class NavA3COutput(NamedTuple):
    """What :meth:`NavA3C.forward` (shapes ``(T, B, ...)``) and :meth:`NavA3C.step` (``(B, ...)``) return.

    ``logits``: policy logits (..., A).  ``value``: (...).  ``depth1_logits`` and
    ``depth2_logits``: (..., 64, 8), cells in row-major order of the 4x16 grid, or None when
    the head is off.  ``loop_logit``: (...) or None.  ``state``: the new ``(h1, c1, h2, c2)``.
    """

    logits: torch.Tensor
    value: torch.Tensor
    depth1_logits: torch.Tensor | None
    depth2_logits: torch.Tensor | None
    loop_logit: torch.Tensor | None
    state: State


class NavA3C(nn.Module):
    """The NavA3C network with optional D1, D2 and L heads (see the module docstring)."""

    def __init__(self, config: NavA3CConfig | None = None):
        """Builds the layers that ``config`` (default :class:`NavA3CConfig`) asks for."""
        super().__init__()
        self.config = cfg = config if config is not None else NavA3CConfig()
        size = cfg.image_size
        size = (size - cfg.conv1_kernel) // cfg.conv1_stride + 1
        size = (size - cfg.conv2_kernel) // cfg.conv2_stride + 1
        self.encoder = nn.Sequential(
            layer_init(nn.Conv2d(3, cfg.conv1_channels, cfg.conv1_kernel, cfg.conv1_stride)), nn.ReLU(),
            layer_init(nn.Conv2d(cfg.conv1_channels, cfg.conv2_channels, cfg.conv2_kernel,
                                 cfg.conv2_stride)), nn.ReLU(),
            nn.Flatten(),
            layer_init(nn.Linear(cfg.conv2_channels * size * size, cfg.fc_size)),
            *([nn.LayerNorm(cfg.fc_size)] if cfg.encoder_layer_norm else []), nn.ReLU(),
        )
        self.lstm1 = nn.LSTM(cfg.fc_size + 1, cfg.lstm1_size)
        self.lstm2 = nn.LSTM(cfg.fc_size + cfg.lstm1_size + cfg.num_actions + cfg.velocity_size,
                             cfg.lstm2_size)
        for lstm in (self.lstm1, self.lstm2):
            for name, param in lstm.named_parameters():
                if "bias" in name:
                    nn.init.constant_(param, 0.0)
                else:
                    nn.init.orthogonal_(param, 1.0)
        self.policy = layer_init(nn.Linear(cfg.lstm2_size, cfg.num_actions), std=0.01)
        self.value = layer_init(nn.Linear(cfg.lstm2_size, 1), std=1.0)
        depth_out = cfg.depth_cells * cfg.depth_bins
        d1_in = cfg.lstm1_size if cfg.depth1_input == "lstm1" else cfg.fc_size
        self.depth1_head = aux_head(d1_in, depth_out, cfg.aux_hidden) if cfg.depth1 else None
        self.depth2_head = aux_head(cfg.lstm2_size, depth_out, cfg.aux_hidden) if cfg.depth2 else None
        self.loop_head = aux_head(cfg.lstm2_size, 1, cfg.aux_hidden) if cfg.loop_closure else None

    def initial_state(self, batch_size: int) -> State:
        """Zero recurrent state ``(h1, c1, h2, c2)``, each ``(batch_size, hidden)``."""
        p = next(self.parameters())
        z1 = torch.zeros(batch_size, self.config.lstm1_size, device=p.device, dtype=p.dtype)
        z2 = torch.zeros(batch_size, self.config.lstm2_size, device=p.device, dtype=p.dtype)
        return (z1, z1.clone(), z2, z2.clone())

    def encode(self, rgb) -> torch.Tensor:
        """Encoder features ``(N, fc_size)`` of ``(N, H, W, 3)`` images (uint8; any dtype is scaled by 1/255)."""
        rgb = torch.as_tensor(rgb, device=next(self.parameters()).device)
        # Scale the contiguous (N, H, W, 3) array, then view it as NCHW: converting the permuted
        # view instead measured 2.7x slower for a (168, 84, 84, 3) batch (strided copies).
        x = rgb.float().mul_(1.0 / 255.0) if rgb.dtype == torch.uint8 else rgb.float() * (1.0 / 255.0)
        return self.encoder(x.permute(0, 3, 1, 2))

    def _lstm_inputs(self, e, prev_action, prev_reward, velocity):
        """LSTM1's and LSTM2's non-recurrent inputs for features ``e`` (..., fc)."""
        cfg = self.config
        lead = e.shape[:-1]
        r = torch.as_tensor(prev_reward, dtype=e.dtype, device=e.device).reshape(*lead, 1)
        prev_action = torch.as_tensor(prev_action, device=e.device).long().reshape(lead)
        a = F.one_hot(prev_action.clamp(min=0), cfg.num_actions).to(e.dtype)
        a = a * (prev_action >= 0).unsqueeze(-1).to(e.dtype)
        extra = [a]
        if cfg.velocity_input:
            if velocity is None:
                raise ValueError("this NavA3C takes the velocity input (velocity_input=True); pass velocity")
            extra.append(torch.as_tensor(velocity, dtype=e.dtype, device=e.device).reshape(*lead, 3))
        return torch.cat([e, r * cfg.reward_input_scale], dim=-1), torch.cat(extra, dim=-1)

    def forward(self, rgb, prev_action, prev_reward, state: State, done_mask=None,
                velocity=None) -> NavA3COutput:
        """Runs time-major sequences through the network.

        ``rgb``: (T, B, H, W, 3), uint8 (any dtype is scaled by 1/255).  ``prev_action``: (T, B)
        ints, -1 for none (a zero one-hot).  ``prev_reward``: (T, B), raw rewards.  ``state``:
        the state before step 0.  ``done_mask``: optional (T, B) bools, True where a step is the
        first of a new episode; the state is zeroed before such a step, exactly as step-by-step
        acting with a reset would do.  ``velocity``: (T, B, 3), needed when the config's
        ``velocity_input`` is on (see :func:`velocity_features`).  Each LSTM runs over the whole
        run of steps between resets.
        """
        cfg = self.config
        rgb = torch.as_tensor(rgb, device=next(self.parameters()).device)
        T, B = rgb.shape[:2]
        e = self.encode(rgb.reshape(T * B, *rgb.shape[2:])).reshape(T, B, -1)
        x1, extra = self._lstm_inputs(e, prev_action, prev_reward, velocity)

        # Split the sequence where any row starts an episode; inside a segment nothing resets.
        starts = [0]
        if done_mask is not None:
            done_mask = torch.as_tensor(done_mask, device=e.device).bool().reshape(T, B)
            starts += [t for t in done_mask.any(dim=1).nonzero().flatten().tolist() if t > 0]
        h1, c1, h2, c2 = (s.unsqueeze(0) for s in state)
        out1, out2 = [], []
        for i, t0 in enumerate(starts):
            t1 = starts[i + 1] if i + 1 < len(starts) else T
            if done_mask is not None:
                keep = (~done_mask[t0]).to(e.dtype).view(1, B, 1)
                h1, c1, h2, c2 = h1 * keep, c1 * keep, h2 * keep, c2 * keep
            y1, (h1, c1) = self.lstm1(x1[t0:t1], (h1, c1))
            y2, (h2, c2) = self.lstm2(torch.cat([e[t0:t1], y1, extra[t0:t1]], dim=-1), (h2, c2))
            out1.append(y1)
            out2.append(y2)
        y1, y2 = torch.cat(out1), torch.cat(out2)

        def depth(head, features):
            return None if head is None else head(features).reshape(T, B, cfg.depth_cells, cfg.depth_bins)

        return NavA3COutput(
            logits=self.policy(y2),
            value=self.value(y2).squeeze(-1),
            depth1_logits=depth(self.depth1_head, y1 if cfg.depth1_input == "lstm1" else e),
            depth2_logits=depth(self.depth2_head, y2),
            loop_logit=None if self.loop_head is None else self.loop_head(y2).squeeze(-1),
            state=(h1[0], c1[0], h2[0], c2[0]),
        )

    def step(self, rgb, prev_action, prev_reward, state: State, done=None, velocity=None) -> NavA3COutput:
        """One acting step for a batch: ``rgb`` (B, H, W, 3), ``prev_action`` (B,), ``prev_reward`` (B,).

        The same weights and code as :meth:`forward` with T = 1; outputs have no time axis.
        ``done``: optional (B,) bools, True where this step starts an episode (state zeroed).
        """
        prev_action = torch.as_tensor(prev_action).reshape(1, -1)
        prev_reward = torch.as_tensor(prev_reward).reshape(1, -1)
        done = None if done is None else torch.as_tensor(done).reshape(1, -1)
        velocity = None if velocity is None else torch.as_tensor(velocity).reshape(1, -1, 3)
        out = self.forward(torch.as_tensor(rgb).unsqueeze(0), prev_action, prev_reward, state, done,
                           velocity)
        return NavA3COutput(*(None if v is None else v[0] for v in out[:5]), state=out.state)


# ----------------------------------------------------------------------------------------------
# 3. Acting
# ----------------------------------------------------------------------------------------------

def velocity_features(velocity) -> np.ndarray:
    """The env's ``velocity`` observation(s) (..., 3) as the network's input: divided by top speeds."""
    top = np.array([GEOMETRY.forward_speed, GEOMETRY.strafe_speed, GEOMETRY.turn_speed], np.float32)
    return np.asarray(velocity, dtype=np.float32) / top


def policy_step(model: NavA3C, rgb, prev_action, prev_reward, state: State, velocity=None):
    """One acting step for a batch of B agents: ``(logits (B, A), value (B,), new state)``.

    The math of ``model.step`` without the auxiliary heads, with the LSTMs as
    ``torch.lstm_cell`` on the weights of ``model``'s ``nn.LSTM`` layers (``nn.LSTM`` on a
    single step costs ~0.5 ms on CPU, the cell ~0.1 ms).  ``rgb``: (B, H, W, 3) uint8;
    ``prev_action``, ``prev_reward``: (B,); ``velocity``: (B, 3) features when the model takes
    them.  Call it under ``torch.no_grad()`` when acting.
    """
    e = model.encode(np.ascontiguousarray(rgb))
    x1, extra = model._lstm_inputs(e, np.asarray(prev_action), np.asarray(prev_reward, np.float32),
                                   velocity)
    h1, c1, h2, c2 = state
    l1, l2 = model.lstm1, model.lstm2
    h1, c1 = torch.lstm_cell(x1, (h1, c1), l1.weight_ih_l0, l1.weight_hh_l0, l1.bias_ih_l0, l1.bias_hh_l0)
    h2, c2 = torch.lstm_cell(torch.cat([e, h1, extra], dim=1), (h2, c2), l2.weight_ih_l0,
                             l2.weight_hh_l0, l2.bias_ih_l0, l2.bias_hh_l0)
    return model.policy(h2), model.value(h2)[:, 0], (h1, c1, h2, c2)


def choose_actions(logits: torch.Tensor, rng: np.random.Generator, greedy: bool = False) -> np.ndarray:
    """Actions (B,) int64 from policy logits (B, A): sampled with ``rng``, or the most likely."""
    if greedy:
        return torch.argmax(logits, dim=-1).numpy().astype(np.int64)
    p = F.softmax(logits.double(), dim=-1).numpy()
    u = rng.random((len(p), 1))
    return np.minimum((np.cumsum(p, axis=1) <= u).sum(axis=1), p.shape[1] - 1).astype(np.int64)


def action_log_probs(logits: torch.Tensor, actions) -> np.ndarray:
    """``log pi(action)`` (B...,) float32 of policy logits (B..., A) at ``actions`` (B...,) ints."""
    log_probs = F.log_softmax(logits.detach().float(), dim=-1)
    index = torch.as_tensor(np.asarray(actions), dtype=torch.long).unsqueeze(-1)
    return log_probs.gather(-1, index).squeeze(-1).numpy()


# ----------------------------------------------------------------------------------------------
# 4. Auxiliary targets (numpy)
# ----------------------------------------------------------------------------------------------

def depth_targets(depth: np.ndarray, config: NavA3CConfig) -> np.ndarray:
    """Depth classes of metric depth images (..., H, W): int64 (..., cells), row-major over the grid.

    Each image is cropped to ``config.depth_crop``, split into ``depth_grid`` blocks, each
    block's median depth (non-finite values count as ``max_depth``) classified by
    ``depth_bin_edges``: class k means ``edge[k-1] <= d < edge[k]``.  A whole rollout's
    images go in one call.
    """
    depth = np.asarray(depth, dtype=np.float32)
    r0, r1, c0, c1 = config.depth_crop
    rows, cols = config.depth_grid
    lead = depth.shape[:-2]
    crop = depth[..., r0:r1, c0:c1]
    crop = np.where(np.isfinite(crop), crop, np.float32(config.max_depth))
    blocks = crop.reshape(*lead, rows, (r1 - r0) // rows, cols, (c1 - c0) // cols)
    blocks = np.moveaxis(blocks, -3, -2).reshape(*lead, rows * cols, -1)
    medians = np.median(blocks, axis=-1)
    return np.digitize(medians, np.asarray(config.depth_bin_edges, np.float32)).astype(np.int64)


def quantile_bin_edges(depth_samples: np.ndarray, num_bins: int = 8) -> tuple[float, ...]:
    """Interior bin edges (metres) that split ``depth_samples`` into ``num_bins`` equally likely classes.

    Feed it the cell depths of many frames from the real mazes to replace the default
    geometric ``depth_bin_edges``; non-finite samples are ignored.
    """
    x = np.asarray(depth_samples, dtype=np.float64).reshape(-1)
    x = x[np.isfinite(x)]
    return tuple(float(v) for v in np.quantile(x, np.linspace(0, 1, num_bins + 1)[1:-1]))


def loop_closure_labels(positions: np.ndarray, config: NavA3CConfig, respawns=None) -> np.ndarray:
    """Loop-closure labels of one episode: float32 (T,), 1.0 at step t when the agent closes a loop.

    Step t closes a loop when some earlier step s (``loop_min_gap <= t - s``, and ``<=
    loop_max_gap`` unless that is None) has
    ``|p_t - p_s| < loop_eta1`` and some step u between them has ``|p_u - p_s| > loop_eta2``.
    ``positions``: (T, 2) (or (T, >=2); only x, y are used).  ``respawns``: optional (T,) bools,
    True where the agent was respawned onto that position; with ``loop_reset_on_respawn`` the
    steps before it are forgotten (s must be at or after the latest respawn up to t).
    O(T^2) memory and time: a few tens of milliseconds for T = 1200.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(len(positions), -1)[:, :2]
    T = len(p)
    if T == 0:
        return np.zeros(0, dtype=np.float32)
    dist = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])  # dist[t, s]
    t_idx, s_idx = np.arange(T)[:, None], np.arange(T)[None, :]
    # farthest[t, s] = max over s <= u <= t of dist[u, s]: how far the agent got from p_s by t.
    # (Including u = t is harmless: a closing step has dist < eta1 < eta2.)
    farthest = np.maximum.accumulate(np.where(t_idx >= s_idx, dist, 0.0), axis=0)
    gap = t_idx - s_idx
    closes = (dist < config.loop_eta1) & (farthest > config.loop_eta2) & (gap >= config.loop_min_gap)
    if config.loop_max_gap is not None:
        closes &= gap <= config.loop_max_gap
    if respawns is not None and config.loop_reset_on_respawn:
        marks = np.where(np.asarray(respawns, dtype=bool), np.arange(T), 0)
        closes &= s_idx >= np.maximum.accumulate(marks)[:, None]
    return closes.any(axis=1).astype(np.float32)


class LoopClosureTracker:
    """Loop-closure labels of B concurrent episodes, one step at a time (equal to ``loop_closure_labels``).

    Keeps each episode's positions and, for every earlier step s, the farthest the agent has been
    from p_s since; a step of all B episodes costs one O(B t) numpy pass instead of the O(t^2)
    episode matrix.
    """

    def __init__(self, config: NavA3CConfig, batch: int = 1, capacity: int = 1024):
        """Tracks ``batch`` episodes, each with room for ``capacity`` steps (it grows as needed)."""
        self.config = config
        self._p = np.zeros((batch, capacity, 2))
        self._far = np.zeros((batch, capacity))
        self.n = np.zeros(batch, dtype=np.int64)

    def reset(self, rows=None) -> None:
        """Starts new episodes in ``rows`` (default: all); their history is forgotten."""
        if rows is None:
            self.n[:] = 0
        else:
            self.n[rows] = 0

    def add(self, xy, respawned=None) -> np.ndarray:
        """Appends every episode's next position (B, 2); returns their labels (B,) float32.

        ``respawned`` (B,) bools: rows whose agent was just respawned; with
        ``loop_reset_on_respawn`` their history restarts at this position.
        """
        cfg = self.config
        if respawned is not None and cfg.loop_reset_on_respawn:
            self.n[np.asarray(respawned, dtype=bool)] = 0
        xy = np.asarray(xy, dtype=np.float64).reshape(len(self.n), -1)[:, :2]
        t = self.n.copy()
        if t.max() >= self._p.shape[1]:
            self._p = np.concatenate([self._p, np.zeros_like(self._p)], axis=1)
            self._far = np.concatenate([self._far, np.zeros_like(self._far)], axis=1)
        rows = np.arange(len(t))
        self._p[rows, t] = xy
        self._far[rows, t] = 0.0
        self.n += 1
        width = int(t.max())
        if width == 0:
            return np.zeros(len(t), dtype=np.float32)
        past = self._p[:, :width]
        dist = np.hypot(past[..., 0] - xy[:, None, 0], past[..., 1] - xy[:, None, 1])
        s = np.arange(width)[None, :]
        valid = s < t[:, None]
        far = np.where(valid, np.maximum(self._far[:, :width], dist), 0.0)
        self._far[:, :width] = far
        gap = t[:, None] - s
        ok = valid & (gap >= cfg.loop_min_gap)
        if cfg.loop_max_gap is not None:
            ok &= gap <= cfg.loop_max_gap
        return np.any(ok & (dist < cfg.loop_eta1) & (far > cfg.loop_eta2), axis=1).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# 5. Returns and losses
# ----------------------------------------------------------------------------------------------

def discounts_from_dones(dones: np.ndarray, gamma: float) -> np.ndarray:
    """Per-step discounts for :func:`n_step_returns`: ``gamma``, or 0 after a terminal step."""
    return gamma * (1.0 - np.asarray(dones, dtype=np.float64))


def n_step_returns(rewards, values, bootstrap_value, discounts) -> tuple[np.ndarray, np.ndarray]:
    """A3C's n-step returns and advantages of a rollout, in numpy (float32 results).

    ``rewards``, ``values``, ``discounts``: (T,) or (T, B); ``bootstrap_value``: () or (B,),
    the value of the observation after the last step.  ``R_T = bootstrap_value``,
    ``R_t = rewards[t] + discounts[t] * R_{t+1}``, advantage ``R_t - values[t]``.

    ``discounts[t]`` is the discount applied to what follows step t: ``gamma`` normally, 0 when
    step t is terminal (see :func:`discounts_from_dones`).  A time-limit truncation is not
    terminal and must bootstrap: at the rollout's last step that is just ``bootstrap_value``
    = V(final observation); at a step t inside the rollout, add ``gamma * V(final observation
    of that episode)`` to ``rewards[t]`` and set ``discounts[t] = 0`` (exactly equivalent).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    discounts = np.asarray(discounts, dtype=np.float64)
    ret = np.broadcast_to(np.asarray(bootstrap_value, dtype=np.float64), rewards.shape[1:]).copy()
    returns = np.empty_like(rewards)
    for t in reversed(range(len(rewards))):
        ret = rewards[t] + discounts[t] * ret
        returns[t] = ret
    advantages = returns - np.asarray(values, dtype=np.float64)
    return returns.astype(np.float32), advantages.astype(np.float32)


LOSS_TERMS = ("policy", "value", "entropy", "depth1", "depth2", "loop")


def a3c_losses(output: NavA3COutput, actions, returns, advantages, depth_targets, loop_labels
               ) -> dict[str, torch.Tensor]:
    """A3C and auxiliary loss terms of a ``forward`` output over (T, B) steps, each a scalar tensor.

    ``actions`` (T, B) ints; ``returns``, ``advantages`` (T, B) (treated as constants);
    ``depth_targets`` (T, B, cells) int classes, used by D1 and D2; ``loop_labels`` (T, B) in
    {0, 1}.  Numpy or torch inputs.  Targets of a head that is off may be None.  Every term is
    a mean over steps (depth also over cells), one per name of :data:`LOSS_TERMS`:

    ``policy = -mean(log pi(a) * advantage)``, ``value = 0.5 * mean((return - V)^2)``,
    ``entropy = mean(H(pi))``, ``depth1``/``depth2`` cross-entropy and ``loop`` BCE with
    logits (each 0 when its head is off).  The trainer weighs them into its total.
    """
    logits = output.logits
    dev = logits.device
    actions = torch.as_tensor(actions, device=dev).long()
    returns = torch.as_tensor(returns, device=dev, dtype=logits.dtype)
    advantages = torch.as_tensor(advantages, device=dev, dtype=logits.dtype).detach()

    log_probs = F.log_softmax(logits, dim=-1)
    log_prob_a = log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    losses = {
        "policy": -(log_prob_a * advantages).mean(),
        "value": 0.5 * (returns - output.value).pow(2).mean(),
        "entropy": -(log_probs.exp() * log_probs).sum(-1).mean(),
    }
    zero = logits.new_zeros(())
    for name, depth_logits in (("depth1", output.depth1_logits), ("depth2", output.depth2_logits)):
        if depth_logits is None:
            losses[name] = zero
            continue
        if depth_targets is None:
            raise ValueError(f"{name} head is on but depth_targets is None")
        target = torch.as_tensor(depth_targets, device=dev).long().reshape(-1)
        losses[name] = F.cross_entropy(depth_logits.reshape(-1, depth_logits.shape[-1]), target)
    if output.loop_logit is None:
        losses["loop"] = zero
    else:
        if loop_labels is None:
            raise ValueError("loop-closure head is on but loop_labels is None")
        labels = torch.as_tensor(loop_labels, device=dev, dtype=logits.dtype)
        losses["loop"] = F.binary_cross_entropy_with_logits(output.loop_logit, labels)
    return losses


def non_finite_parameters(model: nn.Module) -> list[str]:
    """Names of ``model``'s parameters holding a NaN or infinity (empty when all are finite)."""
    return [name for name, p in model.named_parameters() if not bool(torch.isfinite(p).all())]
