"""Stacked ReLU MLPs (one ``baddbmm`` per layer over G independent networks) with a
hand-written backward.

The lockstep trainer's networks are stacked: layer ``k`` of all G networks is one weight
``[G, in, out]``. An actor or critic call is one autograd node here instead of ~20 (one or
two per layer plus the reshapes around it), which matters because eager PyTorch spends about
as long dispatching a small op as computing it. The backward also skips what no one needs
(weight gradients of detached layers, the state gradient of a critic), masks the ReLU
gradient in place, and computes the products of the 1-wide critic output layer as a
row-vector product or a broadcast, which MKL's batched GEMM handles poorly.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx

from metapg_gp.language.nets import LOG_STD_MAX, LOG_STD_MIN, DistParams

_relu_backward_ = torch.ops.aten.threshold_backward.grad_input


def _forward(layers: Sequence[Tensor], x: Tensor) -> list[Tensor]:
    """Outputs of every layer (hidden ones after the in-place ReLU)."""
    n = len(layers) // 2
    outs = []
    for k in range(n):
        x = torch.baddbmm(layers[2 * k + 1], x, layers[2 * k])
        if k < n - 1:
            x = torch.relu_(x)  # baddbmm's backward does not need its output
        outs.append(x)
    return outs


def mlp_forward(layers: Sequence[Tensor], x: Tensor) -> Tensor:
    """Forward only: ``x [G, B, in] -> [G, B, out]`` (no activation after the last layer)."""
    with torch.no_grad():
        return _forward(layers, x)[-1]


def _weight_grad(inp: Tensor, g: Tensor) -> Tensor:
    """``inp^T @ g`` ``[G, in, out]``; as ``(g^T @ inp)^T`` when ``out`` is 1 (same memory)."""
    if g.shape[-1] == 1:
        return torch.bmm(g.transpose(1, 2), inp).view(inp.shape[0], inp.shape[-1], 1)
    return torch.bmm(inp.transpose(1, 2), g)


def _input_grad(g: Tensor, w: Tensor) -> Tensor:
    """``g @ w^T``; a broadcast product when ``w`` is 1-wide."""
    return g * w.transpose(1, 2) if w.shape[-1] == 1 else torch.bmm(g, w.transpose(1, 2))


def _backward(inputs: Sequence[Tensor], weights: Sequence[Tensor], g: Tensor,
              need_layers: Sequence[bool], first_cols: slice | None
              ) -> tuple[Tensor | None, list[Tensor | None]]:
    """Backward of :func:`_forward`.

    Args:
        inputs: Input of each layer (the first is the MLP input, the others post-ReLU).
        weights: Weight of each layer.
        g: Gradient of the output ``[G, B, out]`` (contiguous).
        need_layers: Per tensor ``[W1, b1, W2, ...]``, whether its gradient is needed.
        first_cols: Columns of the MLP input whose gradient is needed (None: none).

    Returns:
        The input gradient for ``first_cols`` and the layer gradients (None where unneeded).
    """
    n = len(weights)
    grads: list[Tensor | None] = [None] * (2 * n)
    for k in reversed(range(n)):
        inp, w = inputs[k], weights[k]
        if need_layers[2 * k]:
            grads[2 * k] = _weight_grad(inp, g)
        if need_layers[2 * k + 1]:
            grads[2 * k + 1] = g.sum(dim=1, keepdim=True)
        if k == 0:
            if first_cols is None:
                return None, grads
            return _input_grad(g, w[:, first_cols]), grads
        g = _masked(_input_grad(g, w), inp)
    raise AssertionError("unreachable")


def _masked(g: Tensor, post_relu: Tensor) -> Tensor:
    """ReLU backward in place: ``g[post_relu <= 0] = 0``."""
    return _relu_backward_(g, post_relu, 0.0, grad_input=g)


class _Actor(torch.autograd.Function):
    """``(mean, log_std)`` of stacked actors; ``log_std`` clamped to [-20, 2] like SB3."""

    @staticmethod
    def forward(ctx: FunctionCtx, state: Tensor, act_dim: int,  # type: ignore[override]
                *layers: Tensor) -> tuple[Tensor, Tensor]:
        outs = _forward(layers, state)
        raw = outs[-1][..., act_dim:]
        ctx.save_for_backward(state, *outs[:-1], *layers[0::2], raw)
        ctx.act_dim = act_dim  # type: ignore[attr-defined]
        return outs[-1][..., :act_dim], raw.clamp(LOG_STD_MIN, LOG_STD_MAX)

    @staticmethod
    def backward(ctx: FunctionCtx, g_mean: Tensor,  # type: ignore[override]
                 g_log_std: Tensor) -> tuple[Tensor | None, ...]:
        *saved, raw = ctx.saved_tensors  # type: ignore[attr-defined]
        need = ctx.needs_input_grad  # type: ignore[attr-defined]
        n = len(saved) // 2
        in_range = (raw >= LOG_STD_MIN) & (raw <= LOG_STD_MAX)  # clamp's gradient mask
        g = torch.cat([g_mean, g_log_std * in_range], dim=-1)
        cols = slice(0, saved[0].shape[-1]) if need[0] else None
        d_state, grads = _backward(saved[:n], saved[n:], g, need[2:], cols)
        return (d_state, None, *grads)


class _Critic(torch.autograd.Function):
    """K stacked critics per seed on ``cat(state, action)``: ``[N, B, K]``."""

    @staticmethod
    def forward(ctx: FunctionCtx, state: Tensor, action: Tensor,  # type: ignore[override]
                n_critics: int, *layers: Tensor) -> Tensor:
        x = _critic_input(state, action, n_critics)
        outs = _forward(layers, x)
        ctx.save_for_backward(x, *outs[:-1], *layers[0::2])
        ctx.dims = (state.shape[-1], n_critics)  # type: ignore[attr-defined]
        N, B = state.shape[0], state.shape[1]
        return outs[-1].view(N, n_critics, B).transpose(1, 2)

    @staticmethod
    def backward(ctx: FunctionCtx, g_q: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        saved = ctx.saved_tensors  # type: ignore[attr-defined]
        need = ctx.needs_input_grad  # type: ignore[attr-defined]
        S, K = ctx.dims  # type: ignore[attr-defined]
        n = (len(saved) + 1) // 2
        N, B = g_q.shape[0], g_q.shape[1]
        # contiguous: with one seed the reshape is a strided view, and a strided sum over B
        # rounds differently from the contiguous one every other stack size gets
        g = g_q.transpose(1, 2).reshape(N * K, B, 1).contiguous()
        D = saved[0].shape[-1]
        cols = slice(0 if need[0] else S, D if need[1] else S)
        d_x, grads = _backward(saved[:n], saved[n:], g, need[3:],
                               cols if cols.start < cols.stop else None)
        d_state = d_action = None
        if d_x is not None:
            d_x = d_x.view(N, K, B, -1).sum(dim=1)
            if need[0]:
                d_state = d_x[..., :S]
            if need[1]:
                d_action = d_x[..., S - cols.start:]
        return (d_state, d_action, None, *grads)


def _critic_input(state: Tensor, action: Tensor, n_critics: int) -> Tensor:
    """``cat(state, action)`` repeated for the K critics: ``[N * K, B, S + A]``."""
    x = torch.cat([state, action], dim=-1)
    N, B, D = x.shape
    return x.unsqueeze(1).expand(N, n_critics, B, D).reshape(N * n_critics, B, D)


def _tracks(*tensors: Tensor) -> bool:
    return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)


def actor_forward(layers: Sequence[Tensor], state: Tensor, act_dim: int) -> DistParams:
    """Pre-squash Gaussian of stacked actors for states ``[N, B, S]``."""
    if _tracks(state, *layers):
        mean, log_std = _Actor.apply(state, act_dim, *layers)
        return DistParams(mean, log_std)
    out = mlp_forward(layers, state)
    return DistParams(out[..., :act_dim], out[..., act_dim:].clamp(LOG_STD_MIN, LOG_STD_MAX))


def critic_forward(layers: Sequence[Tensor], state: Tensor, action: Tensor,
                   n_critics: int) -> Tensor:
    """All K critics of N seeds: ``[N, B, K]`` for ``state [N, B, S]``, ``action [N, B, A]``."""
    if state.shape[:-1] != action.shape[:-1]:  # broadcast outside, so autograd reduces it
        lead = torch.broadcast_shapes(state.shape[:-1], action.shape[:-1])
        state = state.expand(*lead, state.shape[-1])
        action = action.expand(*lead, action.shape[-1])
    if _tracks(state, action, *layers):
        return _Critic.apply(state, action, n_critics, *layers)
    with torch.no_grad():
        N, B = state.shape[0], state.shape[1]
        q = _forward(layers, _critic_input(state, action, n_critics))[-1]
        return q.view(N, n_critics, B).transpose(1, 2)
