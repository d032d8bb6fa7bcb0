"""One lockstep gradient step for N seeds of one loss graph (docs/design.md "Compile and train").

The order inside an update is SB3 SAC's, as in :class:`metapg_gp.train.sb3.EvolvedSAC`:
critic loss -> critic Adam step -> policy loss with the updated critics -> actor Adam step ->
Polyak update of the targets (one ``lerp_`` over their flat buffer). Both passes get the same noise.

A seed whose loss is non-finite is frozen before the step is applied: from then on its
gradients are zeroed and its Adam moments are zero, so its actor and critics stop changing
(its targets keep converging to its frozen critics); the other seeds are independent slices
of every batched matmul and elementwise kernel and are not affected.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import torch
from torch import Tensor

from metapg_gp.language.nets import LossInputs, Networks, squash_log_prob, squash_sample
from metapg_gp.train.hyperparams import SACHyperparams
from metapg_gp.train.mlp import actor_forward
from metapg_gp.train.optim import StackedAdam
from metapg_gp.train.stacked import StackedNetworks, StackedParams, detached


class StackedLoss(Protocol):
    """The two losses of every stacked agent ``[G]`` (a :class:`~metapg_gp.genome.compile.
    CompiledLoss` or a :class:`~metapg_gp.genome.batch.CompiledBatch`)."""

    def critic_loss(self, nets: Networks, batch: LossInputs, noise: Tensor | None) -> Tensor:
        ...

    def policy_loss(self, nets: Networks, batch: LossInputs, noise: Tensor | None) -> Tensor:
        ...


def loss_grads(loss: Tensor, params: Sequence[Tensor]) -> list[Tensor]:
    """Per-seed gradients of the per-seed losses ``[N]`` (zeros where a parameter is unused)."""
    if not loss.requires_grad:
        return [torch.zeros_like(p) for p in params]
    return list(torch.autograd.grad(loss.sum(), params, allow_unused=True,
                                    materialize_grads=True))


class LockstepLearner:
    """Stacked parameters, optimizers and the update of N seeds.

    Args:
        loss: The compiled losses of the stacked agents.
        params: Stacked parameters (see :class:`~metapg_gp.train.stacked.StackedParams`).
        hp: Hyperparameters (``learning_rate``, ``tau`` are used here).
    """

    def __init__(self, loss: StackedLoss, params: StackedParams, hp: SACHyperparams) -> None:
        self.loss = loss
        self.params = params
        self.tau = hp.tau
        self.n_seeds = params.n_seeds
        K, A = params.n_critics, params.act_dim
        self.critic_opt = StackedAdam(params.critic, lr=hp.learning_rate,
                                      flat=params.flat["critic"])
        self.actor_opt = StackedAdam(params.actor, lr=hp.learning_rate,
                                     flat=params.flat["actor"])
        target = detached(params.target)
        # Critic pass: only the critics record gradients; policy pass: only the actor.
        self._critic_nets = StackedNetworks(detached(params.actor), params.critic, target, K, A)
        self._policy_nets = StackedNetworks(params.actor, detached(params.critic), target, K, A)
        self._act_nets = StackedNetworks(detached(params.actor), [], [], K, A)
        self._target_flat = params.flat["target"]
        self._critic_flat = params.flat["critic"]
        self.frozen = torch.zeros(self.n_seeds, dtype=torch.bool)
        self.any_frozen = False
        self.messages = [""] * self.n_seeds
        self.updates = 0
        self.last_entropy: Tensor | None = None
        self.last_grad_norm: Tensor | None = None

    def __getstate__(self) -> dict[str, Any]:
        """Everything but the compiled loss (a closure; the owner compiles it again and sets
        :attr:`loss` after unpickling, see :mod:`metapg_gp.train.checkpoint`)."""
        return {k: v for k, v in self.__dict__.items() if k != "loss"}

    # ------------------------------------------------------------------ update
    def update(self, batch: LossInputs, noise: Tensor,
               entropy_noise: Tensor | None = None) -> Tensor:
        """One gradient step for all seeds; returns the per-seed finite flags ``[N]`` (bool).

        Args:
            batch: Minibatch ``[N, B, d]`` per field.
            noise: ``[N, n_noise, B, A]``, used by both passes.
            entropy_noise: ``[N, B, A]``: also log each seed's policy entropy and actor
                gradient norm of this update in :attr:`last_entropy` / :attr:`last_grad_norm`
                (the paper's analysis figure; same definitions as ``EvolvedSAC``).
        """
        critic_loss = self.loss.critic_loss(self._critic_nets, batch, noise)
        grads = loss_grads(critic_loss, self.params.critic)
        ok = torch.isfinite(critic_loss)
        self._mask(ok, grads, self.params.n_critics)
        self.critic_opt.step(grads)

        policy_loss = self.loss.policy_loss(self._policy_nets, batch, noise)
        grads = loss_grads(policy_loss, self.params.actor)
        ok &= torch.isfinite(policy_loss)
        self._mask(ok, grads, 1)
        if entropy_noise is not None:
            self._diagnose(batch.s, grads, entropy_noise)
        self.actor_opt.step(grads)

        self._target_flat.lerp_(self._critic_flat, self.tau)
        self.updates += 1
        return ok

    @torch.no_grad()
    def _diagnose(self, states: Tensor, grads: Sequence[Tensor], eps: Tensor) -> None:
        """Per seed: ``-mean log pi(a~|s)`` over the batch's states with a fresh sample ``eps``
        (before the actor step), and the L2 norm of all actor gradients."""
        dist = actor_forward(self._act_nets.actor, states, self.params.act_dim)
        _, u = squash_sample(dist, eps)
        self.last_entropy = -squash_log_prob(dist, u).mean(dim=(-2, -1))
        N = self.n_seeds
        sq = torch.stack([g.reshape(N, -1).square().sum(dim=1) for g in grads]).sum(dim=0)
        self.last_grad_norm = sq.sqrt()

    def _mask(self, ok: Tensor, grads: list[Tensor], per_seed: int) -> None:
        """Freeze seeds that are not ok and zero the gradients of all frozen seeds."""
        if not self.any_frozen and bool(ok.all()):
            return
        new = ~ok.cpu() & ~self.frozen
        if bool(new.any()):
            what = "critic" if per_seed > 1 else "policy"
            self.freeze(new, f"non-finite {what} loss at update {self.updates + 1}")
        rows = self.frozen.repeat_interleave(per_seed).to(grads[0].device)
        for g in grads:
            g[rows] = 0.0

    @torch.no_grad()
    def freeze(self, seeds: Tensor, message: str) -> None:
        """Freeze seeds (bool mask ``[N]``): zero their Adam moments; later grads are zeroed.

        Args:
            seeds: Which seeds to freeze (already frozen ones keep their first message).
            message: Why, recorded per newly frozen seed.
        """
        for i in torch.nonzero(seeds & ~self.frozen).flatten().tolist():
            self.messages[i] = message
        self.frozen |= seeds
        self.any_frozen = bool(self.frozen.any())
        for opt, per_seed in ((self.critic_opt, self.params.n_critics), (self.actor_opt, 1)):
            rows = self.frozen.repeat_interleave(per_seed).to(opt.params[0].device)
            opt.zero_rows([rows] * len(opt.params))

    def sweep_tiny_moments(self) -> None:
        """Adam moments below 1e-30 to zero (:meth:`StackedAdam.sweep_tiny`)."""
        self.critic_opt.sweep_tiny()
        self.actor_opt.sweep_tiny()

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: Tensor, noise: Tensor | None = None) -> Tensor:
        """Actions in [-1, 1] for states ``[N, M, S]``: ``tanh(mean)`` when ``noise`` is None
        (deterministic), else the squashed reparameterized sample (SB3's exploration)."""
        dist = self._act_nets.policy(obs)
        action = torch.tanh(dist.mean) if noise is None else squash_sample(dist, noise)[0]
        if self.any_frozen:  # a frozen seed may hold non-finite parameters: act neutrally
            action[self.frozen.to(action.device)] = 0.0
        return action

    @torch.no_grad()
    def finite_seeds(self) -> Tensor:
        """Per-seed flag ``[N]``: all of the seed's parameters are finite."""
        N = self.n_seeds
        flags = torch.ones(N, dtype=torch.bool, device=self.params.actor[0].device)
        for group in (self.params.actor, self.params.critic, self.params.target):
            for t in group:
                flags &= torch.isfinite(t.reshape(N, -1)).all(dim=1)
        return flags.cpu()

