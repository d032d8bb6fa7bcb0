"""Test helper: an ``EvolvedSAC`` model's weights in the lockstep trainer's module layout."""

from __future__ import annotations

import torch

from metapg_gp.language.nets import MLPNetworks
from metapg_gp.train.sb3 import EvolvedSAC


def sb3_to_mlp(model: EvolvedSAC, obs_dim: int, act_dim: int) -> MLPNetworks:
    """The SB3 model's actor, critics and target critics copied into ``MLPNetworks`` (same
    module layout), so one seed of the lockstep trainer starts from the same weights."""
    nets = MLPNetworks(obs_dim, act_dim)
    with torch.no_grad():
        nets.latent.load_state_dict(model.actor.latent_pi.state_dict())
        nets.mu.load_state_dict(model.actor.mu.state_dict())
        nets.log_std.load_state_dict(model.actor.log_std.state_dict())
        for k in range(2):
            nets.critics[k].load_state_dict(model.critic.q_networks[k].state_dict())
            nets.targets[k].load_state_dict(model.critic_target.q_networks[k].state_dict())
    return nets
