"""Adam over stacked parameters, one fused kernel call per step.

Adam is elementwise, so one Adam over a stacked tensor ``[N, ...]`` is N independent per-seed
Adams (all seeds step together, so they share the step count and bias correction). This is
``torch.optim.Adam`` with SB3's settings (betas 0.9/0.999, eps 1e-8, no weight decay) calling
the same fused kernel ``torch.optim.Adam(fused=True)`` uses, without the per-step Python of
``torch.optim`` (param groups, state dicts, grad lookups).

Given the flat buffer the parameters are views of (:func:`~metapg_gp.train.stacked.flat_buffer`),
the moments are flat too and a step is one kernel over the buffer, with no scalar remainder
whose rounding would depend on how many seeds share it (see :mod:`metapg_gp.train.stacked`);
the gradients are copied into one flat buffer first.

A seed is frozen by :meth:`StackedAdam.zero_rows` of its rows while the caller zeroes its
gradients: Adam's update ``m / (sqrt(v) + eps)`` is then exactly zero, so its parameters no
longer change while the other seeds' updates are untouched.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor


class StackedAdam:
    """Adam for a list of stacked parameter tensors (leading dim = seeds or seeds x critics).

    Args:
        params: Parameter tensors, updated in place.
        lr: Learning rate.
        betas: Adam's ``(beta1, beta2)``.
        eps: Adam's epsilon.
        flat: The flat buffer ``params`` are consecutive views of, from its start (None:
            separate tensors, one kernel call over the list).
    """

    def __init__(self, params: Sequence[Tensor], *, lr: float = 3e-4,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8,
                 flat: Tensor | None = None) -> None:
        from metapg_gp.train.stacked import views_of

        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.flat = flat
        if flat is None:
            self.exp_avg = [torch.zeros_like(p, requires_grad=False) for p in self.params]
            self.exp_avg_sq = [torch.zeros_like(p, requires_grad=False) for p in self.params]
        else:
            shapes = [p.shape for p in self.params]
            self._moments = (torch.zeros_like(flat), torch.zeros_like(flat))
            self.exp_avg = views_of(self._moments[0], shapes)
            self.exp_avg_sq = views_of(self._moments[1], shapes)
            self._grad = torch.zeros_like(flat)
            self._used = sum(p.numel() for p in self.params)
        device = self.params[0].device
        # The fused kernel reads one step tensor per parameter; all share one counter.
        self._step = torch.zeros((), dtype=torch.float32, device=device)
        self._steps = [self._step] * len(self.params)
        self._fused = device.type in ("cpu", "cuda")

    @property
    def step_count(self) -> int:
        return int(self._step.item())

    @torch.no_grad()
    def step(self, grads: Sequence[Tensor]) -> None:
        """One Adam step with ``grads`` (aligned with ``params``)."""
        self._step.add_(1.0)
        b1, b2 = self.betas
        if self.flat is not None:
            torch.cat([g.reshape(-1) for g in grads], out=self._grad[:self._used])
            params, grads = [self.flat], [self._grad]
            m, v = [self._moments[0]], [self._moments[1]]
        else:
            params, m, v = self.params, self.exp_avg, self.exp_avg_sq
        if self._fused:
            torch._fused_adam_(params, list(grads), m, v, [], self._steps[:len(params)],
                               lr=self.lr, beta1=b1, beta2=b2, weight_decay=0.0,
                               eps=self.eps, amsgrad=False, maximize=False)
            return
        t = float(self._step.item())  # portable path (other devices)
        bc1, bc2 = 1 - b1**t, 1 - b2**t
        torch._foreach_lerp_(m, list(grads), 1 - b1)
        torch._foreach_mul_(v, b2)
        torch._foreach_addcmul_(v, list(grads), list(grads), 1 - b2)
        denom = torch._foreach_sqrt(v)
        torch._foreach_div_(denom, bc2**0.5)
        torch._foreach_add_(denom, self.eps)
        torch._foreach_addcdiv_(params, m, denom, -self.lr / bc1)

    @torch.no_grad()
    def zero_rows(self, rows: Sequence[Tensor]) -> None:
        """Zero the moments of some rows (a bool mask over dim 0 per parameter): with zero
        gradients from then on, those rows' updates are exactly zero."""
        for m, v, r in zip(self.exp_avg, self.exp_avg_sq, rows, strict=True):
            m[r] = 0.0
            v[r] = 0.0

    @torch.no_grad()
    def sweep_tiny(self, tiny: float = 1e-30) -> None:
        """Set moments with ``|x| < tiny`` to zero before they decay into denormals.

        A dead unit's first moment decays by 0.9 per step, from 1e-30 to the denormal range
        in ~175 steps, and denormal arithmetic is many times slower in threads without
        flush-to-zero. The effect on a step is below ``lr * tiny / eps``.
        """
        moments = self._moments if self.flat is not None else (*self.exp_avg, *self.exp_avg_sq)
        for t in moments:
            t.masked_fill_(t.abs() < tiny, 0.0)
