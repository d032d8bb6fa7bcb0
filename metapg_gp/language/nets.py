"""The contract between a loss graph and the networks it trains (docs/design.md "Compile and
train").

A compiled loss sees the networks only through :class:`Networks`, and the replay batch only
through :class:`LossInputs`, so the SB3 subclass and the lockstep trainer share one compiled
loss. The tanh-squashed Gaussian follows SB3's ``SquashedDiagGaussianDistribution`` exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SB3 sac/policies.py
_SQUASH_EPS = 1e-6  # SB3 SquashedDiagGaussianDistribution.epsilon
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class LossInputs(NamedTuple):
    """One replay minibatch, tensors ``[..., B, d]`` (SB3's ``ReplayBufferSamples``, typed).

    Attributes:
        s: States ``[B, S]``.
        a: Actions in the policy's [-1, 1] space ``[B, A]``.
        r: Rewards, already multiplied by the reward scale ``[B, 1]``.
        s_next: Next states ``[B, S]``.
        gamma: Per-sample discount ``gamma * (1 - done)`` ``[B, 1]``.
    """

    s: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    s_next: torch.Tensor
    gamma: torch.Tensor


class DistParams(NamedTuple):
    """Pre-squash Gaussian parameters of ``pi(.|state)``; ``log_std`` already clamped."""

    mean: torch.Tensor
    log_std: torch.Tensor


class Networks(Protocol):
    """What a compiled loss calls. Shapes carry any leading dims ``[...]``."""

    def policy(self, state: torch.Tensor) -> DistParams:
        """Gaussian parameters for states ``[..., B, S]`` -> two ``[..., B, A]``."""
        ...

    def critic(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """All K critics stacked on the last axis: ``[..., B, K]``."""
        ...

    def target_critic(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Target critics (Polyak copies, never trained): ``[..., B, K]``."""
        ...


def squash_sample(dist: DistParams, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterized sample: returns ``(tanh(u), u)`` with ``u = mean + std * noise``."""
    u = dist.mean + dist.log_std.exp() * noise
    return torch.tanh(u), u


def squash_log_prob(dist: DistParams, u: torch.Tensor) -> torch.Tensor:
    """log-density of ``tanh(u)`` under the squashed Gaussian, summed over actions ``[..., 1]``.

    Same formula as SB3: Gaussian log-prob of ``u`` minus ``log(1 - tanh(u)^2 + 1e-6)``.
    """
    var_term = ((u - dist.mean) / dist.log_std.exp()) ** 2
    gauss = -0.5 * var_term - dist.log_std - 0.5 * math.log(2 * math.pi)
    correction = torch.log(1 - torch.tanh(u) ** 2 + _SQUASH_EPS)
    return (gauss - correction).sum(dim=-1, keepdim=True)


class _SquashedGaussian(torch.autograd.Function):
    """``(tanh(u), log pi(tanh(u)))`` for ``u = mean + exp(log_std) * noise`` as one autograd
    node with a hand-written backward (see :func:`squash_sample_log_prob`)."""

    @staticmethod
    def forward(ctx: Any, mean: torch.Tensor, log_std: torch.Tensor,  # type: ignore[override]
                noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        std = log_std.exp()
        action = torch.tanh(torch.addcmul(mean, std, noise))
        one_minus = action.square().neg_().add_(1.0)
        gauss = noise.square().mul_(-0.5).sub_(log_std).sub_(_HALF_LOG_2PI)
        log_prob = gauss.sub_(torch.log(one_minus + _SQUASH_EPS)).sum(dim=-1, keepdim=True)
        ctx.save_for_backward(std, noise, action, one_minus)
        return action, log_prob

    @staticmethod
    def backward(ctx: Any, g_action: torch.Tensor | None,  # type: ignore[override]
                 g_log_prob: torch.Tensor | None
                 ) -> tuple[torch.Tensor | None, torch.Tensor | None, None]:
        std, noise, action, one_minus = ctx.saved_tensors
        du = torch.zeros_like(action) if g_action is None else g_action * one_minus
        if g_log_prob is not None:  # d/du of -log(1 - tanh(u)^2 + eps)
            du.addcmul_(g_log_prob, 2.0 * action * one_minus / (one_minus + _SQUASH_EPS))
        d_log_std = du * std * noise
        if g_log_prob is not None:  # the Gaussian term's -log_std
            d_log_std.sub_(g_log_prob)
        return du, d_log_std, None


def squash_sample_log_prob(dist: DistParams, noise: torch.Tensor
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`squash_sample` and :func:`squash_log_prob` of that sample in one step: returns
    ``(tanh(u), log_prob [..., 1])``.

    The same formula as SB3's, with the Gaussian term of the reparameterized sample written as
    ``-noise^2 / 2`` (SB3's ``((u - mean) / std)^2`` is that value up to rounding, and its
    gradient with respect to ``mean`` and ``log_std`` is zero). One autograd node instead of
    ~20 small ones per call, which the lockstep trainer's fixed per-update cost feels.
    """
    mean, log_std = dist
    if not (mean.shape == log_std.shape == noise.shape):  # broadcasting: the generic path
        action, u = squash_sample(dist, noise)
        return action, squash_log_prob(dist, u)
    return _SquashedGaussian.apply(mean, log_std, noise)


def inverse_squash(action: torch.Tensor) -> torch.Tensor:
    """``atanh`` with SB3's clamp (``TanhBijector.inverse``) for actions not sampled here."""
    eps = torch.finfo(action.dtype).eps
    return torch.atanh(action.clamp(min=-1.0 + eps, max=1.0 - eps))


def mlp(sizes: Sequence[int], *, out_act: bool = False) -> nn.Sequential:
    """ReLU MLP with torch's default Linear init (as SB3's ``create_mlp``)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or out_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class MLPNetworks(nn.Module):
    """Reference actor + K critics + target critics with SB3's SAC architecture.

    Used for fingerprints, primitive validation and tests; the engines bring their own
    implementations of :class:`Networks` with the same architecture.

    Args:
        obs_dim: State size S.
        act_dim: Action size A.
        hidden: Hidden layer sizes (ReLU).
        n_critics: K.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 n_critics: int = 2) -> None:
        super().__init__()
        self.latent = mlp([obs_dim, *hidden], out_act=True)
        self.mu = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)
        self.critics = nn.ModuleList(mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(n_critics))
        self.targets = nn.ModuleList(mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(n_critics))
        self.targets.load_state_dict(self.critics.state_dict())
        self.targets.requires_grad_(False)

    def policy_parameters(self) -> list[nn.Parameter]:
        """Parameters the policy loss trains."""
        return [*self.latent.parameters(), *self.mu.parameters(), *self.log_std.parameters()]

    def critic_parameters(self) -> list[nn.Parameter]:
        """Parameters the critic loss trains."""
        return list(self.critics.parameters())

    def policy(self, state: torch.Tensor) -> DistParams:
        h = self.latent(state)
        return DistParams(self.mu(h), self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX))

    def critic(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([state, action], dim=-1)
        return torch.cat([q(x) for q in self.critics], dim=-1)

    def target_critic(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([state, action], dim=-1)
        return torch.cat([q(x) for q in self.targets], dim=-1)


@dataclass
class EvalContext:
    """What the actor-critic language's context-aware primitives (networks, sampling) see
    while a loss graph runs.

    Attributes:
        nets: The networks.
        batch: The minibatch.
        noise: Standard-normal noise ``[..., M, B, A]``, one slot per active sample node.
        slot: Noise slot of the sample node being evaluated (set by the evaluator).
        sampled: ``id(action) -> (dist, log_prob)`` for sampled actions, so that ``log_prob``
            of a sampled action under its own distribution is the density computed with the
            sample from its pre-squash value, exactly as SB3 does.
    """

    nets: Networks
    batch: LossInputs
    noise: torch.Tensor | None
    slot: int = 0
    sampled: dict[int, tuple[DistParams, torch.Tensor]] = field(default_factory=dict)
