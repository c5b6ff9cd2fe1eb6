"""Is a checkpoint's LSTM1 saturated?  Encoder output and LSTM1 gate statistics on real frames.

    python benchmarks/lstm_saturation.py runs/NAME/checkpoint.pt [more checkpoints ...]

Plays 64 random-action steps on 09x09 map 127 (seed 0) and feeds the frames through each
checkpoint's encoder.  Prints the encoder output's mean, maximum and active fraction, and the
mean |pre-activation| of LSTM1's input gates from the encoder (previous reward 0) with the
fraction beyond |3|, where sigmoid and tanh are flat and gradients stop.  A freshly initialised
network is printed first as the baseline of the same run.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from mjnav import suite
from mjnav.agents.nav_a3c import NavA3C, NavA3CConfig
from mjnav.agents.nav_a3c_agent import policy_from_checkpoint, read_checkpoint


def frames(steps: int = 64) -> torch.Tensor:
    """(steps, 84, 84, 3) uint8 frames of random actions on map 127."""
    env = suite.load("nav_maze", "static_goal_static_spawn_static_map", {"map_id": 127, "random": 0})
    rng = np.random.default_rng(0)
    env.reset()
    out = [env.step(np.int32(rng.integers(4))).observation["rgb"] for _ in range(steps)]
    env.close()
    return torch.from_numpy(np.stack(out))


@torch.no_grad()
def saturation(model: NavA3C, rgb: torch.Tensor) -> dict:
    """Encoder output and LSTM1 input-gate statistics of ``model`` on ``rgb``."""
    e = model.encode(rgb)
    x1 = torch.cat([e, torch.zeros(len(e), 1)], dim=1)
    gates = x1 @ model.lstm1.weight_ih_l0.T + model.lstm1.bias_ih_l0
    return {"enc_mean": float(e.mean()), "enc_max": float(e.max()), "enc_active": float((e > 0).float().mean()),
            "gate_abs": float(gates.abs().mean()), "gate_flat": float((gates.abs() > 3).float().mean())}


def main() -> None:
    """Prints one row per checkpoint beside a fresh network."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rgb = frames()
    print(f"{'network':48s} {'step':>8s} {'enc mean':>9s} {'enc max':>8s} {'active':>7s} "
          f"{'|gate|':>7s} {'|gate|>3':>9s}")
    rows = [("fresh NavA3C (no LayerNorm)", 0, NavA3C(NavA3CConfig(encoder_layer_norm=False)))]
    for path in args.checkpoints:
        raw = read_checkpoint(path)
        rows.append((path, raw["global_step"], policy_from_checkpoint(raw, path)))
    for name, step, model in rows:
        s = saturation(model, rgb)
        print(f"{name:48s} {step:8d} {s['enc_mean']:9.2f} {s['enc_max']:8.1f} {s['enc_active']:7.2f} "
              f"{s['gate_abs']:7.2f} {s['gate_flat']:9.2f}")


if __name__ == "__main__":
    main()
