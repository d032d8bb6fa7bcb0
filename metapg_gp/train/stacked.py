"""N seeds' SAC networks as stacked tensors, evaluated as one batched matmul per layer.

The lockstep trainer (docs/design.md "Compile and train") trains N seeds of one loss graph at
once. Instead of ``vmap`` over N copies of ``nn.Linear`` modules, every layer of every seed
(and of every one of the K critics) is one slice of a stacked weight ``[G, in, out]`` and a
layer is one ``torch.baddbmm`` over ``G = N`` (actor) or ``G = N * K`` (critics), with a
hand-written backward (:mod:`metapg_gp.train.mlp`). Compiled losses are polymorphic in
leading dims, so they run unchanged on ``[N, B, d]`` tensors, and because seed ``i``'s loss
depends only on seed ``i``'s parameters, the gradient of the sum of the N per-seed losses is
each seed's own gradient.

**Flat storage.** Each group of layers (actor, critics, targets) lives in one flat buffer,
zero-padded to a multiple of :data:`FLAT_ALIGN` floats, and the layer tensors are views of it.
The optimizer and the Polyak update then run as one kernel over the whole buffer with no
scalar remainder: torch's vectorized kernels compute the last ``numel % 8`` elements of a
tensor in a scalar loop, and for Adam's second moment the two paths round differently (the
vector one fuses a multiply-add). Per-layer tensors put a seed's 1-wide output bias in that
remainder or not depending on how many seeds share the stack, which made a seed's training
depend on its batch-mates (``docs/results/spread``); in a padded flat buffer every element
is in the vector body, whatever the stack's size or the seed's position in it.

The architecture and init are SB3 SAC's (``create_mlp``, torch's default ``nn.Linear`` init):
actor ``S -> 256 -> 256 -> (mu, log_std)`` with ReLU and ``log_std`` clamped to [-20, 2],
critics ``S + A -> 256 -> 256 -> 1``, targets initialized as copies of the critics. The two
actor heads are fused into one ``[H, 2A]`` layer (same init distribution, one matmul).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from metapg_gp.language.nets import DistParams, MLPNetworks
from metapg_gp.train.mlp import actor_forward, critic_forward

FLAT_ALIGN = 64
"""Floats a flat parameter buffer is padded to a multiple of (covers AVX-512's 16 lanes,
unrolled)."""


def layer_shapes(groups: int, sizes: Sequence[int]) -> list[tuple[int, int, int]]:
    """Shapes of ``[W1, b1, W2, b2, ...]``: ``W: [G, in, out]``, ``b: [G, 1, out]``."""
    out: list[tuple[int, int, int]] = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
        out += [(groups, fan_in, fan_out), (groups, 1, fan_out)]
    return out


def flat_buffer(shapes: Sequence[Sequence[int]], device: torch.device | str = "cpu"
                ) -> tuple[Tensor, list[Tensor]]:
    """A zeroed flat buffer padded to a multiple of :data:`FLAT_ALIGN` and one contiguous
    view of it per shape, in order."""
    sizes = [math.prod(s) for s in shapes]
    flat = torch.zeros(math.ceil(sum(sizes) / FLAT_ALIGN) * FLAT_ALIGN, device=device)
    return flat, views_of(flat, shapes)


def views_of(flat: Tensor, shapes: Sequence[Sequence[int]]) -> list[Tensor]:
    """The consecutive views of ``flat`` with ``shapes`` (see :func:`flat_buffer`)."""
    views, offset = [], 0
    for shape in shapes:
        n = math.prod(shape)
        views.append(flat[offset:offset + n].view(*shape))
        offset += n
    return views


def _uniform_init(layers: Sequence[Tensor], sizes: Sequence[int], gen: torch.Generator) -> None:
    """torch's default ``nn.Linear`` init, in its order (weight, then bias, per layer):
    ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` for both."""
    for k, fan_in in enumerate(sizes[:-1]):
        bound = 1.0 / math.sqrt(fan_in)
        for t in layers[2 * k:2 * k + 2]:
            t.uniform_(-bound, bound, generator=gen)


@dataclass
class StackedParams:
    """Parameters of N seeds, each a list of stacked layer tensors ``[W1, b1, ...]``.

    Attributes:
        actor: Actor layers, ``G = N``; the last layer is the fused ``(mu, log_std)`` head.
        critic: Critic layers, ``G = N * K`` (seed-major: seed ``i``'s critics are rows
            ``i*K .. i*K+K-1``).
        target: Target critic layers, same layout as ``critic``.
        n_seeds: N.
        n_critics: K.
        act_dim: A.
        flat: The flat buffer each group's layers are views of (``"actor"``, ``"critic"``,
            ``"target"``; see the module docstring).
    """

    actor: list[Tensor]
    critic: list[Tensor]
    target: list[Tensor]
    n_seeds: int
    n_critics: int
    act_dim: int
    flat: dict[str, Tensor]

    @classmethod
    def init(cls, generators: Sequence[torch.Generator], obs_dim: int, act_dim: int, *,
             hidden: Sequence[int] = (256, 256), n_critics: int = 2,
             device: torch.device | str = "cpu") -> StackedParams:
        """Fresh parameters with SB3's init, seed ``i``'s drawn from ``generators[i]`` only
        (so a seed's init does not depend on the other seeds); targets copy the critics.

        Args:
            generators: One CPU generator per seed (N = its length).
            obs_dim: State size S.
            act_dim: Action size A.
            hidden: Hidden layer sizes.
            n_critics: K.
            device: Where the parameters live.
        """
        N, K, H = len(generators), n_critics, hidden[-1]
        actor_shapes = layer_shapes(N, [obs_dim, *hidden, 2 * act_dim])
        critic_shapes = layer_shapes(N * K, [obs_dim + act_dim, *hidden, 1])
        flat_actor, actor = flat_buffer(actor_shapes)
        flat_critic, critic = flat_buffer(critic_shapes)
        for i, gen in enumerate(generators):
            _uniform_init([t[i] for t in actor[:-2]], [obs_dim, *hidden], gen)
            # SB3's mu and log_std are two Linear(H, A): draw them one after the other.
            head_w, head_b = actor[-2][i], actor[-1][i]
            for cols in (slice(0, act_dim), slice(act_dim, 2 * act_dim)):
                _uniform_init([head_w[:, cols], head_b[:, cols]], [H, act_dim], gen)
            for k in range(K):
                _uniform_init([t[i * K + k] for t in critic],
                              [obs_dim + act_dim, *hidden, 1], gen)
        flat = {"actor": flat_actor.to(device), "critic": flat_critic.to(device)}
        flat["target"] = flat["critic"].clone()
        actor = views_of(flat["actor"], actor_shapes)
        critic = views_of(flat["critic"], critic_shapes)
        target = views_of(flat["target"], critic_shapes)
        for t in (*actor, *critic):
            t.requires_grad_(True)
        return cls(actor, critic, target, N, K, act_dim, flat)

    def load_seed(self, i: int, nets: MLPNetworks) -> None:
        """Copy a reference :class:`~metapg_gp.language.nets.MLPNetworks` into seed ``i``
        (tests)."""
        K = self.n_critics

        def linears(seq: torch.nn.Module) -> list[torch.nn.Linear]:
            return [m for m in seq.modules() if isinstance(m, torch.nn.Linear)]

        def put(dst: list[Tensor], mods: list[torch.nn.Linear], rows: slice | int) -> None:
            for k, m in enumerate(mods):
                dst[2 * k][rows].copy_(m.weight.detach().T)
                dst[2 * k + 1][rows].copy_(m.bias.detach()[None])

        with torch.no_grad():
            put(self.actor, linears(nets.latent), i)
            A = self.act_dim
            self.actor[-2][i, :, :A].copy_(nets.mu.weight.T)
            self.actor[-2][i, :, A:].copy_(nets.log_std.weight.T)
            self.actor[-1][i, 0, :A].copy_(nets.mu.bias)
            self.actor[-1][i, 0, A:].copy_(nets.log_std.bias)
            for k in range(K):
                put(self.critic, linears(nets.critics[k]), i * K + k)
                put(self.target, linears(nets.targets[k]), i * K + k)


class StackedNetworks:
    """:class:`~metapg_gp.language.nets.Networks` over stacked parameters: inputs ``[N, B, d]``.

    Holds references to the layer tensors (in-place updates are seen at once). Pass detached
    aliases for the networks a pass must not differentiate: the critic pass never trains the
    actor and the policy pass never trains the critics (docs/design.md "Gradients": each loss
    trains only its own networks), which saves recording the actor in one pass and the
    critics' weight gradients in the other.

    Args:
        actor: Actor layers (``G = N``), fused head last.
        critic: Critic layers (``G = N * K``).
        target: Target critic layers (``G = N * K``).
        n_critics: K.
        act_dim: A.
    """

    def __init__(self, actor: Sequence[Tensor], critic: Sequence[Tensor],
                 target: Sequence[Tensor], n_critics: int, act_dim: int) -> None:
        self.actor = list(actor)
        self.critic_layers = list(critic)
        self.target_layers = list(target)
        self.n_critics = n_critics
        self.act_dim = act_dim

    def policy(self, state: Tensor) -> DistParams:
        return actor_forward(self.actor, state, self.act_dim)

    def critic(self, state: Tensor, action: Tensor) -> Tensor:
        return critic_forward(self.critic_layers, state, action, self.n_critics)

    def target_critic(self, state: Tensor, action: Tensor) -> Tensor:
        return critic_forward(self.target_layers, state, action, self.n_critics)

    def restrict(self, rows: slice | Tensor) -> StackedNetworks:
        """The same networks on some of the agents (rows of the actor stack: a slice, whose
        layers are views, or an index tensor, whose layers are gathered); gradients reach
        the full stack (:class:`~metapg_gp.genome.batch.CompiledBatch`)."""
        K = self.n_critics
        if isinstance(rows, slice):
            crows: slice | Tensor = slice(rows.start * K, rows.stop * K)
        else:
            crows = (rows[:, None] * K + torch.arange(K, device=rows.device)).flatten()

        def pick(layers: Sequence[Tensor], r: slice | Tensor) -> list[Tensor]:
            return [t[r] if isinstance(r, slice) else t.index_select(0, r) for t in layers]

        return StackedNetworks(pick(self.actor, rows), pick(self.critic_layers, crows),
                               pick(self.target_layers, crows), K, self.act_dim)


def detached(layers: Sequence[Tensor]) -> list[Tensor]:
    """Aliases sharing storage (and so every in-place update) but recording no gradient."""
    return [t.detach() for t in layers]
