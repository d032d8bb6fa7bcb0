"""The zoo: the SAC warm start and the paper's published evolved losses, as graphs.

Each entry is built from the paper's equations with :class:`GraphBuilder` (identical
subexpressions are one node, so a sampled action used by both losses shares its noise):

- ``sac``: warm start, App. D (alpha = 1; the reward scale is a trainer setting).
- ``cartpole_perf`` / ``cartpole_gen``: RWRL Cartpole best performer / generalizer, Sec. 4.3.
- ``walker_perf`` / ``walker_gen``, ``pendulum_perf`` / ``pendulum_gen``: App. E.1.
- ``ant_perf`` / ``humanoid_perf``: Brax best performers, App. E.2 (max size 80), as printed.
- ``ant_perf_at`` / ``humanoid_perf_at``: our reading of those two, not the printed equations
  (the policy loss's critic term at ã_t; the printed buffer action a_t leaves the actor no
  gradient path from reward).
- ``walker_gen_targ``: our reading of the Walker generalizer, not the printed equation (the
  critic bootstraps from the target critic; the printed online-critic bootstrap does not learn
  here, ``docs/results/walker/README.md``).

Notation: ``Q(s, a)`` is the stack of critics ``[B, K]`` (a loss of that shape is one loss per
critic, the paper's L_Qi); ``min_i`` is ``min_last``. The paper writes the Cartpole performer's
policy term as ``log(min(pi(ã_{t+1}|s_{t+1}), gamma))``; pi is the density, encoded as
``exp(log_prob)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from metapg_gp.genome.graph import DEFAULT_MAX_SIZE, GraphError, LossGraph, Node
from metapg_gp.genome.hashcons import HashCons
from metapg_gp.genome.trees import canonical
from metapg_gp.language.registry import get_language


class GraphBuilder:
    """Builds a graph node by node, hash-consing identical nodes
    (:class:`~metapg_gp.genome.hashcons.HashCons`).

    Inputs are attributes (``b.s``, ``b.policy``, ...); ``b.op(name, *args)`` adds an op.
    """

    def __init__(self, language: str = "actor_critic") -> None:
        self.language = language
        self.pset = get_language(language)
        self._table = HashCons(self.pset.input_names)

    @property
    def nodes(self) -> list[Node]:
        """The distinct nodes so far (inputs first); a node's index is its id."""
        return self._table.nodes

    def __getattr__(self, name: str) -> int:
        if name.startswith("_") or name not in self.pset.inputs:
            raise AttributeError(name)
        return self.pset.input_names.index(name)

    def op(self, name: str, *args: int) -> int:
        """The index of the node ``name(*args)``, added unless an equal node exists."""
        return self._table.intern(name, args)

    def build(self, *outputs: int, name: str | None = None,
              max_size: int = DEFAULT_MAX_SIZE) -> LossGraph:
        """The graph in canonical form (active nodes only, post-order; see ``trees``)."""
        outs = [Node(o, (a,)) for o, a in zip(self.pset.output_names, outputs, strict=True)]
        return canonical(LossGraph([*self.nodes, *outs], max_size=max_size,
                                   language=self.language, name=name))


class LossTerms:
    """The building blocks the published losses share."""

    def __init__(self, b: GraphBuilder) -> None:
        self.b = b
        self.d = b.op("dist", b.policy, b.s)
        self.at = b.op("sample", self.d)                      # ã_t
        self.lp = b.op("log_prob", self.d, self.at)           # log pi(ã_t|s_t)
        self.dn = b.op("dist", b.policy, b.s_next)
        self.an = b.op("sample", self.dn)                     # ã_{t+1}
        self.lpn = b.op("log_prob", self.dn, self.an)         # log pi(ã_{t+1}|s_{t+1})
        self.qsa = b.op("q", b.critic, b.s, b.a)              # Q_i(s_t, a_t)

    def q(self, net: str, state: int, action: int) -> int:
        return self.b.op("q", getattr(self.b, net), state, action)

    def minq(self, net: str, state: int, action: int) -> int:
        return self.b.op("min_last", self.q(net, state, action))

    def target(self, value: int) -> int:
        """r + gamma * value."""
        b = self.b
        return b.op("add2", b.r, b.op("mul2", b.gamma, value))


def sac() -> LossGraph:
    """Warm-start SAC (App. D): L_pi = log pi(ã_t|s_t) - min_i Q_i(s_t, ã_t);
    L_Qi = (r + gamma (min_i Q_targ_i(s_{t+1}, ã_{t+1}) - log pi(ã_{t+1}|s_{t+1})) - Q_i)^2."""
    b = GraphBuilder()
    t = LossTerms(b)
    pol = b.op("sub", t.lp, t.minq("critic", b.s, t.at))
    y = t.target(b.op("sub", t.minq("target_critic", b.s_next, t.an), t.lpn))
    return b.build(pol, b.op("sqdiff", y, t.qsa), name="sac")


def cartpole_perf() -> LossGraph:
    """RWRL Cartpole best performer (Sec. 4.3)."""
    b = GraphBuilder()
    t = LossTerms(b)
    pol = b.op("sub", b.op("log", b.op("min2", b.op("exp", t.lpn), b.gamma)),
               t.minq("critic", b.s, t.at))
    y = t.target(t.q("target_critic", b.s_next, t.an))
    return b.build(pol, b.op("sqdiff", y, t.qsa), name="cartpole_perf")


def cartpole_gen() -> LossGraph:
    """RWRL Cartpole best generalizer (Sec. 4.3)."""
    b = GraphBuilder()
    t = LossTerms(b)
    pol = b.op("sub", t.lp, t.minq("critic", b.s_next, t.at))
    y = t.target(b.op("sub", t.minq("target_critic", b.s_next, t.at), t.lp))
    return b.build(pol, b.op("atan", b.op("sqdiff", y, t.qsa)), name="cartpole_gen")


def walker_perf() -> LossGraph:
    """RWRL Walker best performer (App. E.1)."""
    b = GraphBuilder()
    t = LossTerms(b)
    y = t.target(b.op("sub", t.minq("target_critic", b.s_next, t.an),
                      b.op("atan", b.op("div", b.gamma, t.qsa))))
    pol = b.op("sub", y, t.q("critic", b.s, t.at))
    return b.build(pol, b.op("sqdiff", y, t.qsa), name="walker_perf")


Bootstrap = Literal["online", "constant", "target"]
Improve = Literal["next", "now"]


def walker_gen(*, bootstrap: Bootstrap = "online", improve: Improve = "next") -> LossGraph:
    """RWRL Walker best generalizer (App. E.1), and the readings the Walker diagnosis measures
    (``benchmarks/walker_diagnosis.py``, ``docs/results/walker/README.md``).

    Args:
        bootstrap: The critic target's bootstrapped value ``Q_i(s_{t+1}, ã_{t+1})``:
            ``online``, the printed equation (the online critic, whose value carries gradient
            into the critic); ``constant``, the same behind a stop-gradient
            (``walker_gen_sg``); ``target``, the target critic ``Q_targ_i`` (``walker_gen_targ``,
            our reading, NOT the printed equation: the printed online bootstrap, with or
            without its gradient, does not learn here; the target critic's does).
        improve: The action of the policy loss's improvement term ``-min_i Q_i(s_t, ·)``:
            ``next``, the printed ã_{t+1}; ``now``, ã_t (an ablation, not a reading).
    """
    b = GraphBuilder()
    t = LossTerms(b)
    lp01 = b.op("scale_0p1", t.lpn)
    qn = t.q("critic", b.s_next, t.an)
    ratio = b.op("div", b.op("scale_2", lp01), b.op("sub", qn, lp01))
    pol = b.op("sub", ratio, t.minq("critic", b.s, t.an if improve == "next" else t.at))
    value = t.q("target_critic", b.s_next, t.an) if bootstrap == "target" else qn
    boot = b.op("sub", value, lp01)
    y = t.target(b.op("stop_gradient", boot) if bootstrap == "constant" else boot)
    name = {"online": "walker_gen", "constant": "walker_gen_sg", "target": "walker_gen_targ"}
    return b.build(pol, b.op("sqdiff", y, t.qsa),
                   name=name[bootstrap] + ("" if improve == "next" else "_now"))


def pendulum_perf() -> LossGraph:
    """Gym Pendulum best performer (App. E.1)."""
    b = GraphBuilder()
    t = LossTerms(b)
    pol = b.op("sub", b.op("scale_2", b.op("atan", t.lp)), t.minq("critic", b.s, t.at))
    y = t.target(b.op("sub", t.q("target_critic", b.s_next, t.at), t.lp))
    return b.build(pol, b.op("sqdiff", y, t.qsa), name="pendulum_perf")


def pendulum_gen() -> LossGraph:
    """Gym Pendulum best generalizer (App. E.1)."""
    b = GraphBuilder()
    t = LossTerms(b)
    loglp = b.op("log", t.lp)
    pol = b.op("sub", loglp, t.minq("critic", b.s, t.at))
    y = t.target(b.op("sub", t.q("target_critic", b.s_next, t.at), loglp))
    return b.build(pol, b.op("sqdiff", y, t.qsa), name="pendulum_gen")


def _brax_policy(b: GraphBuilder, t: LossTerms) -> int:
    return b.op("sub", t.lpn, b.op("min_last", t.qsa))


def ant_perf() -> LossGraph:
    """Brax Ant best performer (App. E.2)."""
    b = GraphBuilder()
    t = LossTerms(b)
    pol = _brax_policy(b, t)
    y = t.target(b.op("sub", t.minq("target_critic", b.s, t.an), b.gamma))
    c1 = t.target(b.op("sub", t.minq("critic", b.s_next, t.an), b.gamma))
    cri = b.op("abs", b.op("mul2", b.op("sqdiff", y, t.qsa), c1))
    return b.build(pol, cri, name="ant_perf", max_size=80)


def humanoid_perf() -> LossGraph:
    """Brax Humanoid best performer (App. E.2)."""
    b = GraphBuilder()
    t = LossTerms(b)
    pol = _brax_policy(b, t)
    c2 = t.target(b.op("sub", t.minq("target_critic", b.s, t.an), t.lpn))
    cri = b.op("mul2", b.op("sqdiff", c2, t.qsa), c2)
    return b.build(pol, cri, name="humanoid_perf", max_size=80)


def _brax_policy_at(b: GraphBuilder, t: LossTerms) -> int:
    return b.op("sub", t.lpn, t.minq("critic", b.s, t.at))


def ant_perf_at() -> LossGraph:
    """Our reading of the Brax Ant best performer, NOT the printed equation: the policy
    loss's critic term at the policy's action, ``log pi(ã_{t+1}|s_{t+1}) - min_i Q_i(s_t,
    ã_t)``. The printed ``min_i Q_i(s_t, a_t)`` (buffer action, :func:`ant_perf`) gives the
    actor no gradient path from reward, so it cannot be what reached the paper's scores; the
    paper writes the tilde for every other policy sample. The critic loss is as printed."""
    b = GraphBuilder()
    t = LossTerms(b)
    y = t.target(b.op("sub", t.minq("target_critic", b.s, t.an), b.gamma))
    c1 = t.target(b.op("sub", t.minq("critic", b.s_next, t.an), b.gamma))
    cri = b.op("abs", b.op("mul2", b.op("sqdiff", y, t.qsa), c1))
    return b.build(_brax_policy_at(b, t), cri, name="ant_perf_at", max_size=80)


def humanoid_perf_at() -> LossGraph:
    """Our reading of the Brax Humanoid best performer, NOT the printed equation (see
    :func:`ant_perf_at`): policy loss ``log pi(ã_{t+1}|s_{t+1}) - min_i Q_i(s_t, ã_t)``."""
    b = GraphBuilder()
    t = LossTerms(b)
    c2 = t.target(b.op("sub", t.minq("target_critic", b.s, t.an), t.lpn))
    cri = b.op("mul2", b.op("sqdiff", c2, t.qsa), c2)
    return b.build(_brax_policy_at(b, t), cri, name="humanoid_perf_at", max_size=80)


ZOO: dict[str, Callable[[], LossGraph]] = {
    "sac": sac,
    "cartpole_perf": cartpole_perf,
    "cartpole_gen": cartpole_gen,
    "walker_perf": walker_perf,
    "walker_gen": walker_gen,
    "pendulum_perf": pendulum_perf,
    "pendulum_gen": pendulum_gen,
    "ant_perf": ant_perf,
    "humanoid_perf": humanoid_perf,
    "ant_perf_at": ant_perf_at,
    "humanoid_perf_at": humanoid_perf_at,
    "walker_gen_targ": lambda: walker_gen(bootstrap="target"),
}

DESCRIPTIONS: dict[str, str] = {
    "sac": "Warm-start SAC, alpha = 1 (App. D)",
    "cartpole_perf": "RWRL Cartpole best performer (Sec. 4.3)",
    "cartpole_gen": "RWRL Cartpole best generalizer (Sec. 4.3)",
    "walker_perf": "RWRL Walker best performer (App. E.1)",
    "walker_gen": "RWRL Walker best generalizer (App. E.1)",
    "pendulum_perf": "Gym Pendulum best performer (App. E.1)",
    "pendulum_gen": "Gym Pendulum best generalizer (App. E.1)",
    "ant_perf": "Brax Ant best performer (App. E.2)",
    "humanoid_perf": "Brax Humanoid best performer (App. E.2)",
    "ant_perf_at": "Brax Ant best performer, our reading: min_i Q_i(s_t, ã_t) in the policy "
                   "loss (not the printed equation)",
    "humanoid_perf_at": "Brax Humanoid best performer, our reading: min_i Q_i(s_t, ã_t) in "
                        "the policy loss (not the printed equation)",
    "walker_gen_targ": "RWRL Walker best generalizer, our reading: the critic bootstraps from "
                       "Q_targ_i(s_{t+1}, ã_{t+1}) (not the printed equation)",
}


def get_loss(spec: str | LossGraph) -> LossGraph:
    """A zoo name, a path to a graph JSON file, or a graph itself.

    Raises:
        GraphError: unknown name or unreadable/malformed file, with one clear line.
    """
    if isinstance(spec, LossGraph):
        return spec
    if not isinstance(spec, str):
        raise GraphError(f"a loss must be a LossGraph, a zoo name or a .json graph file, got "
                         f"{type(spec).__name__}")
    if spec in ZOO:
        return ZOO[spec]()
    if spec.endswith(".json"):
        return LossGraph.load(spec)
    raise GraphError(f"unknown loss {spec!r}; expected a zoo name ({', '.join(ZOO)}) "
                     "or a .json graph file")
