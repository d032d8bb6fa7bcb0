"""Gradient fingerprint (App. B "Hashing"): equal gradients share a hash, others do not."""

from __future__ import annotations

import random

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from metapg_gp.genome.fingerprint import fingerprint
from metapg_gp.genome.graph import LossGraph, Node
from metapg_gp.genome.sampling import pad
from metapg_gp.zoo import ZOO, GraphBuilder, LossTerms, sac


def _sac_with(policy: str = "plain", gamma_first: bool = True) -> LossGraph:
    """SAC written in a few equivalent or different ways."""
    b = GraphBuilder()
    t = LossTerms(b)
    pol = b.op("sub", t.lp, t.minq("critic", b.s, t.at))
    if policy == "plus_zero_times":   # pol + 0 * r, with 0 built as (r - r)
        pol = b.op("add2", pol, b.op("mul2", b.op("sub", b.r, b.r), t.qsa))
    elif policy == "doubled":
        pol = b.op("scale_2", pol)
    elif policy == "near_miss":  # pol * 1.001: a 0.1 % larger gradient
        pol = b.op("add2", pol, b.op("scale_0p01", b.op("scale_0p1", pol)))
    elif policy == "no_signal":
        pol = b.op("mul2", b.r, b.gamma)
    elif policy == "overflow":
        x = b.op("abs", b.r)
        for _ in range(3):
            x = b.op("exp", x)    # >= exp(e) ~ 15
        for _ in range(7):
            x = b.op("square", x)  # overflows to inf
        pol = b.op("mul2", t.lp, x)
    v = b.op("sub", t.minq("target_critic", b.s_next, t.an), t.lpn)
    gv = b.op("mul2", b.gamma, v) if gamma_first else b.op("mul2", v, b.gamma)
    y = b.op("add2", b.r, gv)
    if policy == "reassociated":  # y = (r + γ min Q') - γ log π': equal up to rounding
        y = b.op("sub", b.op("add2", b.r, b.op("mul2", b.gamma,
                                               t.minq("target_critic", b.s_next, t.an))),
                 b.op("mul2", b.gamma, t.lpn))
    return b.build(pol, b.op("sqdiff", y, t.qsa))


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_inactive_nodes_do_not_change_the_fingerprint(seed: int) -> None:
    """Any padding (random inactive nodes) keeps the warm start's fingerprint."""
    base = fingerprint(sac())
    assert base.valid and base.digest
    assert fingerprint(pad(sac(), random.Random(seed), 60)).digest == base.digest


def test_identities_share_a_fingerprint() -> None:
    base = fingerprint(sac()).digest
    assert fingerprint(_sac_with(gamma_first=False)).digest == base        # a*b vs b*a
    assert fingerprint(_sac_with(policy="plus_zero_times")).digest == base  # x + 0*y


def test_different_gradients_differ() -> None:
    digests = {name: fingerprint(f()).digest for name, f in ZOO.items()}
    assert len(set(digests.values())) == len(digests)
    assert fingerprint(_sac_with(policy="doubled")).digest != digests["sac"]


def test_invalid_graphs_are_flagged_with_a_reason() -> None:
    fp = fingerprint(_sac_with(policy="no_signal"))
    assert not fp.valid and fp.reason.startswith("no learning signal")
    fp = fingerprint(_sac_with(policy="overflow"))
    assert not fp.valid and fp.reason.startswith("non-finite gradient")
    nodes = list(sac().nodes)
    bad = LossGraph([*nodes[:-1], Node("critic_loss", (3,))])  # critic loss = mean(s)
    fp = fingerprint(bad)
    assert not fp.valid and "critic" in fp.reason


SAC_DIGEST = "65aedd1d14"
"""The warm start's fingerprint (a prefix): run stores key their cache on it."""


def test_the_warm_starts_digest_is_pinned_in_fresh_processes() -> None:
    """Two fresh processes (nothing cached, the global RNG untouched or not) hash SAC to the
    pinned digest: the fixture's networks are drawn from their own seeded generator."""
    import subprocess
    import sys

    probe = ("import torch, sys; torch.manual_seed(int(sys.argv[1])); "
             "from metapg_gp.genome.fingerprint import fingerprint; "
             "from metapg_gp.zoo import sac; print(fingerprint(sac()).digest)")
    out = {subprocess.run([sys.executable, "-c", probe, str(seed)], capture_output=True,
                          text=True, timeout=300, check=True).stdout.strip()
           for seed in (0, 1)}
    assert len(out) == 1 and out.pop().startswith(SAC_DIGEST)
    assert fingerprint(sac()).digest.startswith(SAC_DIGEST)


def test_rounding_absorbs_reassociation_and_keeps_a_near_miss() -> None:
    """The critic target written with γ distributed, (r + γ min Q') - γ log π', has critic
    gradients that differ from SAC's in the last bits (so the rounding is exercised) and
    shares its fingerprint; a policy gradient 0.1 % larger, which ~6 significant digits
    resolve, does not."""
    from metapg_gp.genome.fingerprint import gradients

    pol, cri = gradients(sac())
    _, cri_r = gradients(_sac_with(policy="reassociated"))
    assert not (cri == cri_r).all() and np.allclose(cri, cri_r, rtol=1e-9, atol=1e-15)
    base = fingerprint(sac()).digest
    assert fingerprint(_sac_with(policy="reassociated")).digest == base
    pol_n, _ = gradients(_sac_with(policy="near_miss"))
    assert np.allclose(pol_n, 1.001 * pol, rtol=1e-9)
    assert fingerprint(_sac_with(policy="near_miss")).digest != base


def test_target_critic_values_are_constants() -> None:
    """No gradient reaches the policy through ``Q_targ``: the paper's Walker performer, whose
    policy loss holds ``r + gamma (min_i Q_targ_i(s_{t+1}, ã_{t+1}) - ...)``, trains the policy
    exactly as the same loss with that target behind a stop-gradient (same gradients, so the
    same fingerprint), and a policy loss whose only path to the policy is a target critic has
    no learning signal."""
    from metapg_gp.zoo import GraphBuilder, get_loss

    def walker(stop_target: bool) -> LossGraph:
        b = GraphBuilder()
        at = b.op("sample", b.op("dist", b.policy, b.s))
        an = b.op("sample", b.op("dist", b.policy, b.s_next))
        qsa = b.op("q", b.critic, b.s, b.a)
        tq = b.op("min_last", b.op("q", b.target_critic, b.s_next, an))
        y = b.op("add2", b.r, b.op("mul2", b.gamma,
                                   b.op("sub", tq, b.op("atan", b.op("div", b.gamma, qsa)))))
        pol = b.op("sub", b.op("stop_gradient", y) if stop_target else y,
                   b.op("q", b.critic, b.s, at))
        return b.build(pol, b.op("sqdiff", y, qsa))

    printed = get_loss("walker_perf")
    assert fingerprint(printed).digest == fingerprint(walker(False)).digest
    assert fingerprint(printed).digest == fingerprint(walker(True)).digest
    b = GraphBuilder()
    an = b.op("sample", b.op("dist", b.policy, b.s_next))
    only_target = b.op("neg", b.op("min_last", b.op("q", b.target_critic, b.s_next, an)))
    graph = b.build(only_target, b.op("sqdiff", b.r, b.op("q", b.critic, b.s, b.a)))
    fp = fingerprint(graph)
    assert not fp.valid and "polic" in fp.reason
