"""``EvolvedSAC``: stable-baselines3 SAC trained with an evolved loss graph (docs/design.md
"Compile and train"; paper Sec. 3.1, App. D).

Only :meth:`EvolvedSAC.train` is re-implemented, line for line against SB3 2.x
``SAC.train``: sample a batch -> critic loss -> critic step -> policy loss with the updated
critics -> actor step -> Polyak update. The two losses come from the compiled graph; the
noise of a gradient step is drawn once (``CompiledLoss.noise``, same draws from torch's global
RNG as SB3's two ``rsample`` calls for the SAC graph) and used by both passes. There is no
entropy coefficient and no entropy tuning: alpha is part of the graph (the SAC warm start has
alpha = 1), and the reward scale (paper: 5.0) multiplies ``r`` before the loss.

Threads: ``learn`` runs on ``threads`` torch intra-op threads (one by default, see
:mod:`metapg_gp.train.runtime`) and restores the previous count. A graph that cannot learn
(inconsistent, or no gradient to the policy or the critics) is refused when the model is built.

Status: ``model.status`` is ``"ok"`` or ``"nonfinite"``. When a loss, a gradient or a
parameter is non-finite, the step is not applied, ``status`` becomes ``"nonfinite"``,
``status_message`` says what and when, and ``learn()`` returns at its next rollout without
raising (``collect_rollouts`` reports ``continue_training=False``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.type_aliases import RolloutReturn
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac.policies import Actor
from torch import Tensor

from metapg_gp.genome.compile import CompiledLoss, compile_graph
from metapg_gp.genome.fingerprint import fingerprint
from metapg_gp.genome.graph import GraphError, LossGraph
from metapg_gp.language.nets import DistParams, LossInputs, squash_log_prob, squash_sample
from metapg_gp.status import Status
from metapg_gp.train import runtime
from metapg_gp.zoo import get_loss

DEFAULT_LOSS = "sac"
"""The loss of ``EvolvedSAC(policy, env)`` without ``loss=``: the paper's warm start."""


def null_logger(model: Any) -> None:
    """Give an SB3 model a logger that writes nothing. SB3's default logger, and its
    ``configure(None, [])``, make an empty ``SB3-<date>`` folder in the temp directory."""
    model.set_logger(Logger(folder=None, output_formats=[]))

class SB3Networks:
    """:class:`~metapg_gp.language.nets.Networks` adapter over SB3's SAC modules.

    ``policy`` is ``actor.get_action_dist_params(s)[:2]`` (``log_std`` clamped by SB3),
    ``critic`` / ``target_critic`` are ``torch.cat(critic(s, a), dim=1)``.

    Args:
        actor: SB3 ``Actor``.
        critic: SB3 ``ContinuousCritic``.
        critic_target: Its Polyak copy.

    Attributes:
        policy_grad: When False, the actor runs under ``no_grad`` (the critic pass: the
            critic loss never trains the actor, as SB3's ``with th.no_grad()`` target).
        seen: ``(state, dist)`` of every policy call since the last :meth:`clear`, so the
            trainer can log the entropy of the distribution the policy loss used.
    """

    def __init__(self, actor: Actor, critic: ContinuousCritic,
                 critic_target: ContinuousCritic) -> None:
        self.actor = actor
        self.critic_module = critic
        self.target_module = critic_target
        self.policy_grad = True
        self.seen: list[tuple[Tensor, DistParams]] = []

    def clear(self) -> None:
        self.seen.clear()

    def policy(self, state: Tensor) -> DistParams:
        with torch.set_grad_enabled(self.policy_grad and torch.is_grad_enabled()):
            mean, log_std, _ = self.actor.get_action_dist_params(state)
        dist = DistParams(mean, log_std)
        self.seen.append((state, dist))
        return dist

    def critic(self, state: Tensor, action: Tensor) -> Tensor:
        return torch.cat(self.critic_module(state, action), dim=1)

    def target_critic(self, state: Tensor, action: Tensor) -> Tensor:
        return torch.cat(self.target_module(state, action), dim=1)


def _grad_norm(params: Sequence[Tensor]) -> Tensor:
    """L2 norm of all gradients (non-finite if any gradient is)."""
    return torch.nn.utils.get_total_norm([p.grad for p in params if p.grad is not None])


def _all_finite(tensors: Sequence[Tensor]) -> bool:
    """One check for many tensors: their norms are finite iff all their entries are."""
    return bool(torch.isfinite(torch.stack(torch._foreach_norm(list(tensors)))).all())


class EvolvedSAC(SAC):
    """SB3 SAC whose critic and policy losses are a :class:`~metapg_gp.genome.graph.LossGraph`.

    Args:
        policy: SB3 policy (``"MlpPolicy"``).
        env: Environment or its id.
        loss: The loss: a :class:`LossGraph`, a zoo name or a graph JSON path (default: the
            warm start ``"sac"``: ``EvolvedSAC("MlpPolicy", env)`` trains SAC with alpha = 1
            on rewards scaled by ``reward_scale``).
        reward_scale: Multiplies rewards before the loss (paper App. C: 5.0).
        threads: Torch intra-op threads during ``learn`` (default 1; None: leave torch's).
        log_every: Updates between two entropy / gradient-norm log points (0: never).
        **kwargs: Other ``stable_baselines3.SAC`` arguments. ``ent_coef`` and
            ``target_entropy`` are not accepted (alpha lives in the graph); gSDE is not
            supported (the graph's distribution is the squashed diagonal Gaussian).

    Attributes:
        loss_json: The graph's JSON (saved with the model; ``load`` recompiles it).
        status: ``"ok"`` or ``"nonfinite"``.
        status_message: Empty, or what became non-finite at which update.

    Logged (SB3 logger): ``train/actor_loss``, ``train/critic_loss``, ``train/n_updates``
    every train call; every ``log_every`` updates also ``train/entropy`` (``-mean log
    pi(a~|s)`` over the batch, ``a~`` a fresh sample from a private generator so the training
    RNG stream is untouched) and ``train/actor_grad_norm`` (L2 norm of all actor gradients
    before the step), kept in :attr:`diagnostics` as the lockstep trainer keeps them. Without
    ``tensorboard_log`` and with ``verbose=0`` the logger writes nothing (SB3's default
    would create an empty ``SB3-*`` folder in the temp directory per ``learn``).
    """

    def __init__(self, policy: Any, env: Any, *, loss: LossGraph | str | None = None,
                 reward_scale: float = 5.0, threads: int | None = runtime.DEFAULT_THREADS,
                 log_every: int = 1000, **kwargs: Any) -> None:
        for key in ("ent_coef", "target_entropy"):
            if key in kwargs:
                raise TypeError(f"EvolvedSAC has no {key!r}: alpha is part of the loss graph")
        if kwargs.get("use_sde"):
            raise ValueError("EvolvedSAC does not support gSDE (use_sde=True)")
        init_model = kwargs.pop("_init_setup_model", True)
        if loss is None and init_model:  # (SB3's load builds without a loss, then sets it)
            loss = DEFAULT_LOSS
        graph = get_loss(loss) if loss is not None else None
        if graph is not None:
            fp = fingerprint(graph)
            if not fp.valid:
                raise GraphError(f"EvolvedSAC cannot train this loss: {fp.reason}")
        super().__init__(policy, env, ent_coef=1.0, _init_setup_model=False, **kwargs)
        self.loss_json = graph.to_json() if graph is not None else ""
        self.reward_scale = float(reward_scale)
        self.threads = threads
        self.log_every = int(log_every)
        self.status = Status.OK
        self.status_message = ""
        self.diagnostics: dict[str, list[Any]] = {"updates": [], "entropy": [],
                                                  "actor_grad_norm": []}
        if init_model:
            self._setup_model()

    def learn(self, *args: Any, **kwargs: Any) -> EvolvedSAC:
        """SB3's ``learn`` on :attr:`threads` torch threads (restored afterwards)."""
        with runtime.torch_threads(self.threads):
            return super().learn(*args, **kwargs)

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        super()._setup_model()
        if self.tensorboard_log is None and self.verbose == 0 and not self._custom_logger:
            null_logger(self)
        self.compiled_loss: CompiledLoss = compile_graph(LossGraph.from_json(self.loss_json))
        self.critic_target.requires_grad_(False)  # never trained; Polyak runs under no_grad
        self.loss_networks = SB3Networks(self.actor, self.critic, self.critic_target)
        self._entropy_gen = torch.Generator(device=self.device)
        self._entropy_gen.manual_seed(0 if self.seed is None else int(self.seed))

    @property
    def loss_graph(self) -> LossGraph:
        """The loss graph this model trains with."""
        return self.compiled_loss.graph

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "compiled_loss", "loss_networks",
                "_entropy_gen"]

    # ------------------------------------------------------------------ status
    def _stop(self, what: str, step: int) -> None:
        self.status = Status.NONFINITE
        self.status_message = f"non-finite {what} at update {self._n_updates + step + 1}"
        self.logger.record("train/status", self.status_message, exclude="tensorboard")
        if self.verbose >= 1:
            print(f"EvolvedSAC stopped: {self.status_message}")

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> RolloutReturn:
        """SB3's rollout, or an immediate stop once training went non-finite."""
        if self.status != Status.OK:
            return RolloutReturn(0, 0, continue_training=False)
        return super().collect_rollouts(*args, **kwargs)

    # ------------------------------------------------------------------ train
    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.status != Status.OK:
            return
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update optimizers learning rate
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        self._update_learning_rate(optimizers)

        loss, nets = self.compiled_loss, self.loss_networks
        actor_params = list(self.actor.parameters())
        critic_params = list(self.critic.parameters())
        act_dim = int(np.prod(self.action_space.shape or (1,)))
        actor_losses, critic_losses, entropies, grad_norms = [], [], [], []
        done_steps = 0

        for gradient_step in range(gradient_steps):
            # Sample replay buffer
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # For n-step replay, discount factor is gamma**n_steps (when no early termination)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            batch = LossInputs(
                s=replay_data.observations,
                a=replay_data.actions,
                r=self.reward_scale * replay_data.rewards,
                s_next=replay_data.next_observations,
                gamma=(1 - replay_data.dones) * discounts,
            )
            # One draw per gradient step, shared by both passes (docs/design.md "Update order")
            noise = loss.noise((), batch_size, act_dim, device=self.device)

            # Critic loss: the actor is a constant here (SB3's no_grad target)
            nets.policy_grad = False
            critic_loss = loss.critic_loss(nets, batch, noise)
            nets.policy_grad = True
            critic_losses.append(critic_loss.item())

            # Optimize the critic
            self.critic.optimizer.zero_grad()
            critic_loss.backward(inputs=critic_params)
            if not math.isfinite(critic_losses[-1] + _grad_norm(critic_params).item()):
                self._stop("critic loss or gradient", gradient_step)
                break
            self.critic.optimizer.step()

            # Compute actor loss with the updated critics
            nets.clear()
            actor_loss = loss.policy_loss(nets, batch, noise)
            actor_losses.append(actor_loss.item())

            # Optimize the actor
            self.actor.optimizer.zero_grad()
            actor_loss.backward(inputs=actor_params)
            grad_norm = _grad_norm(actor_params).item()
            if not math.isfinite(actor_losses[-1] + grad_norm):
                self._stop("policy loss or gradient", gradient_step)
                break
            update = self._n_updates + gradient_step + 1
            if self.log_every > 0 and update % self.log_every == 0:
                entropies.append(self._entropy(batch.s))
                grad_norms.append(grad_norm)
                self.diagnostics["updates"].append(update)
                self.diagnostics["entropy"].append(entropies[-1])
                self.diagnostics["actor_grad_norm"].append(grad_norm)
            self.actor.optimizer.step()

            # Update target networks
            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                # Copy running stats, see GH issue #996
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
            done_steps += 1

        if self.status == Status.OK and not _all_finite([*actor_params, *critic_params]):
            self._stop("parameters", done_steps - 1)
        self._n_updates += done_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        if critic_losses:
            self.logger.record("train/critic_loss", np.mean(critic_losses))
        if entropies:
            self.logger.record("train/entropy", np.mean(entropies))
        if grad_norms:
            self.logger.record("train/actor_grad_norm", np.mean(grad_norms))

    @torch.no_grad()
    def _entropy(self, state: Tensor) -> float:
        """``-mean log pi(a~|s)``, reusing the policy pass's distribution on ``s``."""
        dist = next((d for st, d in self.loss_networks.seen if st is state), None)
        if dist is None:
            mean, log_std, _ = self.actor.get_action_dist_params(state)
            dist = DistParams(mean, log_std)
        dist = DistParams(dist.mean.detach(), dist.log_std.detach())
        eps = torch.randn(dist.mean.shape, generator=self._entropy_gen, device=self.device)
        _, u = squash_sample(dist, eps)
        return -float(squash_log_prob(dist, u).mean())
