"""Shared-state optimizers for Hogwild training: :class:`SharedAdam` and :class:`SharedRMSprop`.

Their state (the step counters too) is created eagerly in shared memory, so every worker process
steps the same moments without a lock (Hogwild, Recht et al. 2011; Mnih et al. 2016's shared
RMSProp).  Plain classes, not ``torch.optim``, whose base class costs each worker ~70 MB of
imports.
"""

from __future__ import annotations

import math

import torch


class _SharedOptimizer:
    """Base of the shared-state optimizers: eager state in shared memory, torch's state_dict layout.

    Not a ``torch.optim.Optimizer``: that base class imports ``torch._dynamo`` on first use,
    ~70 MB more in every worker process.  The math is torch's Adam / RMSprop (checked against
    them in the tests) and ``state_dict()`` has ``torch.optim``'s layout (``state`` by parameter
    index, one ``param_groups`` entry).  Hogwild: workers step the same state without a lock.
    """

    STATE_NAMES: tuple[str, ...] = ()

    def __init__(self, params, **hyper):
        self.params = list(params)
        if not self.params:
            raise ValueError("the optimizer got no parameters")
        self.hyper = hyper
        self.state = []
        for p in self.params:
            st = {"step": torch.zeros((), dtype=torch.float32)}  # The step counter too.
            for name in self.STATE_NAMES:
                st[name] = torch.zeros_like(p, memory_format=torch.preserve_format)
            self.state.append(st)
        self.share_memory()

    def share_memory(self):
        """Puts every state tensor (step counters included) in shared memory; returns self."""
        for st in self.state:
            for value in st.values():
                value.share_memory_()
        return self

    @property
    def lr(self) -> float:
        """The current learning rate."""
        return self.hyper["lr"]

    def set_lr(self, lr: float) -> None:
        """Sets the learning rate (for a schedule)."""
        self.hyper["lr"] = float(lr)

    def zero_grad(self) -> None:
        """Drops the parameters' gradients (this process's references)."""
        for p in self.params:
            p.grad = None

    def state_dict(self) -> dict:
        """``{"state": {index: {...}}, "param_groups": [{hyper..., "params": [0..n-1]}]}``."""
        group = {**{k: (tuple(v) if isinstance(v, list) else v) for k, v in self.hyper.items()},
                 "params": list(range(len(self.params)))}
        return {"state": {i: dict(st) for i, st in enumerate(self.state)}, "param_groups": [group]}

    def load_state_dict(self, state_dict: dict) -> None:
        """Copies a :meth:`state_dict` into the shared state tensors in place (hyperparameters too).

        Raises ValueError when it does not fit these parameters.
        """
        try:
            groups, states = state_dict["param_groups"], state_dict["state"]
            indices = [i for g in groups for i in g["params"]]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not an optimizer state dict ({exc!r} missing)") from None
        if len(indices) != len(self.params):
            raise ValueError(f"optimizer state has {len(indices)} parameters, this model has {len(self.params)}")
        for p, st, i in zip(self.params, self.state, indices):
            saved = states.get(i, states.get(str(i)))
            if saved is None:  # Never stepped: zero state.
                for value in st.values():
                    value.zero_()
                continue
            for name, value in st.items():
                if name not in saved:
                    raise ValueError(f"optimizer state of parameter {i} lacks {name!r}")
                src = torch.as_tensor(saved[name])
                if src.shape != value.shape:
                    raise ValueError(f"optimizer state {name!r} of parameter {i} has shape "
                                     f"{tuple(src.shape)}, the parameter {tuple(value.shape)}")
                value.copy_(src)
        for key in self.hyper:
            if key in groups[0]:
                v = groups[0][key]
                self.hyper[key] = tuple(v) if isinstance(v, (list, tuple)) else v

    def _with_grads(self):
        return [(p, st) for p, st in zip(self.params, self.state) if p.grad is not None]


class SharedAdam(_SharedOptimizer):
    """Adam whose moments and step counters live in shared memory (torch.optim.Adam's math).

    Steps with torch's fused CPU Adam kernel (~1 ms for this model, 5x the per-tensor loop),
    falling back to the loop where the kernel is missing.
    """

    STATE_NAMES = ("exp_avg", "exp_avg_sq")

    def __init__(self, params, lr: float = 3e-4, betas=(0.9, 0.999), eps: float = 1e-5):
        super().__init__(params, lr=float(lr), betas=tuple(float(b) for b in betas), eps=float(eps),
                         weight_decay=0.0)

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step on every parameter that has a gradient."""
        pairs = self._with_grads()
        if not pairs:
            return
        lr, (beta1, beta2), eps = self.hyper["lr"], self.hyper["betas"], self.hyper["eps"]
        params = [p for p, _ in pairs]
        grads = [p.grad for p in params]
        m = [st["exp_avg"] for _, st in pairs]
        v = [st["exp_avg_sq"] for _, st in pairs]
        steps = [st["step"] for _, st in pairs]
        torch._foreach_add_(steps, 1)
        if hasattr(torch, "_fused_adam_"):
            torch._fused_adam_(params, grads, m, v, [], steps, lr=lr, beta1=beta1, beta2=beta2,
                               weight_decay=0.0, eps=eps, amsgrad=False, maximize=False)
            return
        for p, g, m_, v_, s in zip(params, grads, m, v, steps):
            t = float(s)
            m_.lerp_(g, 1 - beta1)
            v_.mul_(beta2).addcmul_(g, g, value=1 - beta2)
            denom = (v_.sqrt() / math.sqrt(1 - beta2 ** t)).add_(eps)
            p.addcdiv_(m_, denom, value=-lr / (1 - beta1 ** t))


class SharedRMSprop(_SharedOptimizer):
    """RMSprop (Mnih et al.'s shared RMSProp, no momentum; torch.optim.RMSprop's math) in shared memory."""

    STATE_NAMES = ("square_avg",)

    def __init__(self, params, lr: float = 3e-4, alpha: float = 0.99, eps: float = 1e-5):
        super().__init__(params, lr=float(lr), alpha=float(alpha), eps=float(eps), weight_decay=0.0)

    @torch.no_grad()
    def step(self) -> None:
        """One RMSprop step on every parameter that has a gradient."""
        lr, alpha, eps = self.hyper["lr"], self.hyper["alpha"], self.hyper["eps"]
        for p, st in self._with_grads():
            st["step"].add_(1)
            g = p.grad
            st["square_avg"].mul_(alpha).addcmul_(g, g, value=1 - alpha)
            p.addcdiv_(g, st["square_avg"].sqrt().add_(eps), value=-lr)


def make_optimizer(config, params):
    """The shared-state optimizer that ``config.optimizer`` (an A3CConfig) names, on ``params``."""
    if config.optimizer == "adam":
        return SharedAdam(params, lr=config.lr, betas=config.adam_betas, eps=config.eps)
    return SharedRMSprop(params, lr=config.lr, alpha=config.rmsprop_alpha, eps=config.eps)
