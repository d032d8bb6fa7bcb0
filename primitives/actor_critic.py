"""The paper's actor-critic search language (App. A.1, "List of nodes"), typed as
docs/design.md "The search language" says.

Inputs: ``policy`` (pi), ``critic`` (all K critics, ``[B,K]`` when applied), ``target_critic``,
``s``, ``s_next``, ``a``, ``r``, ``gamma`` (= gamma * (1 - done)). Outputs: ``policy_loss``
and ``critic_loss``, each the mean over all elements of its argument. Operations: add of 2/3/4,
multiply 2/3, subtract, protected divide, the network operations (dist, sample, log_prob, q,
stop-gradient), mean/sum/std over the last axis or the whole array, cumulative and discounted
cumulative sum over the batch axis, squared difference, multiply by -1/0.1/0.01/0.5/2, min/max
over the last axis, element-wise min/max, clamp, abs, square, protected log and exp, and the
trigonometric functions sin, cos, tan, atan (plus tanh).

Protected forms as in the predecessor (brain_autorl ``ops.py``): ``log(|x| + 1e-6)``,
``exp(min(x, 20))``, ``x / (y + 1e-6)``, ``std = sqrt(var + 1e-8)`` (finite gradient at zero
spread). Their SymPy views are the unprotected ``log(|x|)``, ``exp(x)``, ``x/y``, ``std``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import sympy
import torch

from metapg_gp.language import symbols as sy
from metapg_gp.language.kinds import (
    DUMMY_SIZES,
    SCALAR,
    CriticNet,
    Dist,
    PolicyNet,
    Shape,
    ShapeError,
    Tensor,
    broadcast,
)
from metapg_gp.language.nets import (
    DistParams,
    EvalContext,
    LossInputs,
    MLPNetworks,
    inverse_squash,
    squash_log_prob,
    squash_sample_log_prob,
)
from metapg_gp.language.primitive_set import (
    DummyFactory,
    InputSpec,
    OutputSpec,
    TypedPrimitiveSet,
)

EPS = 1e-6
EXP_MAX = 20.0
CLAMP = (-1.0, 1.0)
CUMSUM_DISCOUNT = 0.99  # the paper's gamma


def _last(s: Shape) -> Shape:
    return (s[0], "1")


def _all(s: Shape) -> Shape:
    return SCALAR


def _same(s: Shape) -> Shape:
    return s


def _needs(shape: Shape | None, col: str, what: str) -> Shape:
    if shape is None or shape[1] != col:
        raise ShapeError(f"{what} must have last dim {col}, got {shape}")
    return shape


def _dist_shape(_net: None, state: Shape) -> Shape:
    return (_needs(state, "S", "state")[0], "A")


def _log_prob_shape(dist: Shape, action: Shape) -> Shape:
    rows = broadcast(dist, _needs(action, "A", "action"))[0]
    return (rows, "1")


def _q_shape(_net: None, state: Shape, action: Shape) -> Shape:
    rows = broadcast(_needs(state, "S", "state"), (_needs(action, "A", "action")[0], "S"))[0]
    return (rows, "K")


def _std(x: torch.Tensor, dim: int | tuple[int, ...]) -> torch.Tensor:
    return torch.sqrt(torch.var(x, dim=dim, keepdim=True, correction=0) + 1e-8)


def _disc_cumsum(x: torch.Tensor) -> torch.Tensor:
    """Reverse discounted sum over the batch axis: y_t = sum_{k>=t} 0.99^(k-t) x_k."""
    n = x.shape[-2]
    idx = torch.arange(n, device=x.device)
    power = (idx[None, :] - idx[:, None]).to(x.dtype)
    weights = torch.where(power >= 0, CUMSUM_DISCOUNT ** power.clamp(min=0), 0.0)
    return weights @ x


def _sample(ctx: EvalContext, dist: DistParams) -> torch.Tensor:
    assert ctx.noise is not None, "sample needs noise"
    action, log_prob = squash_sample_log_prob(dist, ctx.noise[..., ctx.slot, :, :])
    ctx.sampled[id(action)] = (dist, log_prob)
    return action


def _log_prob(ctx: EvalContext, dist: DistParams, action: torch.Tensor) -> torch.Tensor:
    known = ctx.sampled.get(id(action))
    if known is not None and known[0] is dist:  # the sample's own density, computed with it
        return known[1]
    return squash_log_prob(dist, inverse_squash(action))


def _sample_sym(d: sympy.Basic) -> sympy.Basic:
    return sy.ATilde(d.args[0]) if isinstance(d, sy.Pi) else sy.ATilde(d)


def _log_prob_sym(d: sympy.Basic, x: sympy.Basic) -> sympy.Basic:
    return sy.LogPi(x, d.args[0] if isinstance(d, sy.Pi) else d)


def _q_sym(net: sympy.Basic, s: sympy.Basic, a: sympy.Basic) -> sympy.Basic:
    return sy.QTargf(s, a) if net == sy.TARGET else sy.Qf(s, a)


def _elementwise(pset: TypedPrimitiveSet, name: str, arity: int, fn: Callable[..., torch.Tensor],
                 sym: Callable[..., sympy.Basic]) -> None:
    pset.add_op(name, [Tensor] * arity, Tensor, fn, shape=broadcast, sympy=sym)


def _unary(pset: TypedPrimitiveSet, name: str, fn: Callable[[torch.Tensor], torch.Tensor],
           sym: Callable[[sympy.Basic], sympy.Basic],
           shape: Callable[[Shape], Shape] = _same) -> None:
    pset.add_op(name, [Tensor], Tensor, fn, shape=shape, sympy=sym)


def target_value(target_critic: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                 state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``Q_targ(s, a)`` as a constant: no gradient reaches any network through it.

    The target critics are Polyak copies that are never trained, and a target *value* is a
    constant of the update, as in every SAC/TD3/DDPG implementation (computed under
    ``no_grad``). Without this, a policy loss that contains the bootstrapped target
    ``r + gamma min_i Q_targ_i(s_{t+1}, ã_{t+1})`` — the paper's Walker performer (App. E.1) —
    would also push the policy to *lower* the target critics' value of its next action, which
    cancels most of its ``- Q(s_t, ã_t)`` improvement signal and kept that loss from learning
    (measured: docs/results/walker-diagnosis). Losses whose policy loss has no target critic
    (SAC and every other published loss) are unchanged.
    """
    return target_critic(state, action).detach()


def _inputs() -> list[InputSpec]:
    return [
        InputSpec("policy", PolicyNet, None, sy.POLICY, lambda c: c.nets.policy),
        InputSpec("critic", CriticNet, None, sy.CRITIC, lambda c: c.nets.critic),
        InputSpec("target_critic", CriticNet, None, sy.TARGET,
                  lambda c: functools.partial(target_value, c.nets.target_critic)),
        InputSpec("s", Tensor, ("B", "S"), sy.s_t, lambda c: c.batch.s),
        InputSpec("s_next", Tensor, ("B", "S"), sy.s_next, lambda c: c.batch.s_next),
        InputSpec("a", Tensor, ("B", "A"), sy.a_t, lambda c: c.batch.a),
        InputSpec("r", Tensor, ("B", "1"), sy.r_t, lambda c: c.batch.r),
        InputSpec("gamma", Tensor, ("B", "1"), sy.gamma, lambda c: c.batch.gamma),
    ]


def _check_context(gen: torch.Generator) -> EvalContext:
    """Small float64 networks, a batch and noise for the declaration checks (own RNG)."""
    B, S, A, K = (DUMMY_SIZES[d] for d in "BSAK")
    with torch.random.fork_rng(devices=[]):  # nn.Linear init draws from the global RNG
        torch.manual_seed(int(torch.randint(2**31, (1,), generator=gen)))
        nets = MLPNetworks(S, A, (8,), K).double()
    batch = LossInputs(*(torch.randn(B, d, generator=gen, dtype=torch.float64)
                         for d in (S, A, 1, S, 1)))
    return EvalContext(nets, batch, torch.randn(1, B, A, generator=gen, dtype=torch.float64))


_DUMMIES: dict[type, DummyFactory] = {
    Dist: lambda ctx, shape, gen: ctx.nets.policy(ctx.batch.s),
    PolicyNet: lambda ctx, shape, gen: ctx.nets.policy,
    CriticNet: lambda ctx, shape, gen: ctx.nets.critic,
}


def actor_critic_set() -> TypedPrimitiveSet:
    """The paper's search language, shared (built once through the language registry)."""
    from metapg_gp.language.registry import get_language

    return get_language("actor_critic")


def build_actor_critic_set() -> TypedPrimitiveSet:
    """Build a fresh copy of the paper's search language (extend it to make your own)."""
    pset = TypedPrimitiveSet("metapg_actor_critic", _inputs(),
                             [OutputSpec("policy_loss", "policy"),
                              OutputSpec("critic_loss", "critic")],
                             check_context=_check_context, dummies=_DUMMIES,
                             kind_shapes={Dist: [("B", "A")]})
    # Networks and distributions.
    pset.add_op("dist", [PolicyNet, Tensor], Dist, lambda pi, s: pi(s), shape=_dist_shape,
                sympy=lambda pi, s: sy.Pi(s))
    pset.add_op("sample", [Dist], Tensor, _sample, shape=_same, sympy=_sample_sym, context=True,
                stochastic=True)
    pset.add_op("log_prob", [Dist, Tensor], Tensor, _log_prob, shape=_log_prob_shape,
                sympy=_log_prob_sym, context=True)
    pset.add_op("q", [CriticNet, Tensor, Tensor], Tensor, lambda q, s, a: q(s, a),
                shape=_q_shape, sympy=_q_sym)
    _unary(pset, "stop_gradient", torch.Tensor.detach, sy.StopGrad)
    # Arithmetic.
    _elementwise(pset, "add2", 2, lambda x, y: x + y, lambda x, y: x + y)
    _elementwise(pset, "add3", 3, lambda x, y, z: x + y + z, lambda x, y, z: x + y + z)
    _elementwise(pset, "add4", 4, lambda w, x, y, z: w + x + y + z,
                 lambda w, x, y, z: w + x + y + z)
    _elementwise(pset, "mul2", 2, lambda x, y: x * y, lambda x, y: x * y)
    _elementwise(pset, "mul3", 3, lambda x, y, z: x * y * z, lambda x, y, z: x * y * z)
    _elementwise(pset, "sub", 2, lambda x, y: x - y, lambda x, y: x - y)
    _elementwise(pset, "div", 2, lambda x, y: x / (y + EPS), lambda x, y: x / y)
    _elementwise(pset, "sqdiff", 2, lambda x, y: (x - y) ** 2, lambda x, y: (x - y) ** 2)
    _elementwise(pset, "min2", 2, torch.minimum, sympy.Min)
    _elementwise(pset, "max2", 2, torch.maximum, sympy.Max)
    for name, c in (("neg", -1), ("scale_0p1", sympy.Rational(1, 10)),
                    ("scale_0p01", sympy.Rational(1, 100)), ("scale_0p5", sympy.Rational(1, 2)),
                    ("scale_2", 2)):
        _unary(pset, name, functools.partial(torch.mul, other=float(c)),
               functools.partial(sympy.Mul, c))
    # Reductions (keepdim) and batch-axis scans.
    _unary(pset, "mean_last", lambda x: x.mean(-1, keepdim=True), sy.MeanI, _last)
    _unary(pset, "sum_last", lambda x: x.sum(-1, keepdim=True), sy.SumI, _last)
    _unary(pset, "std_last", lambda x: _std(x, -1), sy.StdI, _last)
    _unary(pset, "min_last", lambda x: x.min(-1, keepdim=True).values, sy.MinI, _last)
    _unary(pset, "max_last", lambda x: x.max(-1, keepdim=True).values, sy.MaxI, _last)
    _unary(pset, "mean_all", lambda x: x.mean((-2, -1), keepdim=True), sy.MeanAll, _all)
    _unary(pset, "sum_all", lambda x: x.sum((-2, -1), keepdim=True), sy.SumAll, _all)
    _unary(pset, "std_all", lambda x: _std(x, (-2, -1)), sy.StdAll, _all)
    _unary(pset, "cumsum", lambda x: x.cumsum(-2), sy.CumSum)
    _unary(pset, "disc_cumsum", _disc_cumsum, sy.DiscCumSum)
    # Element-wise functions.
    _unary(pset, "clamp", lambda x: x.clamp(*CLAMP),
           lambda x: sympy.Min(sympy.Max(x, CLAMP[0]), CLAMP[1]))
    _unary(pset, "abs", torch.abs, sympy.Abs)
    _unary(pset, "square", torch.square, lambda x: x**2)
    _unary(pset, "log", lambda x: torch.log(x.abs() + EPS), lambda x: sympy.log(sympy.Abs(x)))
    _unary(pset, "exp", lambda x: torch.exp(x.clamp(max=EXP_MAX)), sympy.exp)
    _unary(pset, "sin", torch.sin, sympy.sin)
    _unary(pset, "cos", torch.cos, sympy.cos)
    _unary(pset, "tan", torch.tan, sympy.tan)
    _unary(pset, "atan", torch.atan, sympy.atan)
    _unary(pset, "tanh", torch.tanh, sympy.tanh)
    return pset
