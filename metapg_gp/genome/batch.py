"""K loss graphs compiled into one batched function over K x S stacked agents (docs/design.md
"Many candidates in one lockstep").

The lockstep trainer stacks S seeds of one graph; :class:`CompiledBatch` stacks K graphs as
well, slot ``k * S + s`` being graph ``k`` with seed ``s``. The graphs become one DAG: a node
is identified by its structure (op, arguments, and how many identical nodes come before it
in its graph, so a second ``sample`` of one distribution stays a second draw), nodes that K
mutants of one warm start share are computed once for every slot, and each of the others is
computed for every slot too and used only by the slots of the graphs that hold it. So a
batch runs about as many kernels as its distinct nodes, not K times a graph's, and every
kernel sees one stack of all the slots.

**Independence from batch-mates.** A slot's values and gradients are those its graph gives
alone, bit for bit:

- every op works on the last two axes, each slot on its own;
- nodes run in a canonical order (by depth, then a hash of their structure) that does not
  depend on the batch, so the autograd engine sums a node's gradient contributions in the
  same order alone and in any batch;
- where a node is not held by every graph, its arguments pass through
  ``where(holds, x, x.detach())`` (``where(holds, x, 0)`` into a network), so no gradient,
  finite or not, flows from a slot's unused nodes into what the slot trains; only a graph's
  own output reaches its slots' losses (``where`` again), and a loss that is non-finite
  freezes only its own slots;
- noise is each slot's own (its graph's draws, in its graph's order), and ``log_prob`` of a
  sampled action under its own distribution reuses the sample's density as alone.

The lockstep trainer compiles every graph this way (K = 1 included), so a candidate trained
alone and in a batch run the same code; ``tests/test_batch.py`` holds it to bitwise equality.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from metapg_gp.genome.graph import GraphError, LossGraph
from metapg_gp.language.nets import EvalContext, LossInputs, Networks


@dataclass(frozen=True)
class _Node:
    """One distinct node of the batch: its op (or input name), argument uids, the graphs
    that hold it (per output pass) and, for a stochastic op, each graph's noise slot."""

    name: str
    args: tuple[int, ...]
    depth: int
    canon: str


class CompiledBatch:
    """K graphs of one language as one function of stacked networks, batch and noise.

    Args:
        graphs: The K graphs (one language; each consistent).
        seeds: S, the slots per graph.

    Raises:
        GraphError: an inconsistent graph, or graphs of different languages.

    Attributes:
        graphs: The graphs, in slot order.
        n_noise: Noise slots per agent: the largest of the graphs' (a slot uses the first
            ``noise_counts[k]``).
        noise_counts: Each graph's number of stochastic nodes.
    """

    def __init__(self, graphs: Sequence[LossGraph], seeds: int) -> None:
        if not graphs:
            raise GraphError("a batch needs at least one graph")
        if len({g.language for g in graphs}) > 1:
            raise GraphError("a batch's graphs must share a language, got "
                             f"{sorted({g.language for g in graphs})}")
        for g in graphs:
            errors = g.errors()
            if errors:
                raise GraphError(f"inconsistent graph: {errors[0]}")
        self.graphs = list(graphs)
        self.seeds = seeds
        self._pset = pset = graphs[0].pset
        self._network_kinds = {s.kind for s in pset.inputs.values() if s.shape is None}
        self._nodes: list[_Node] = []
        uid_of: dict[tuple[Any, ...], int] = {}
        # per graph: node index -> uid (active nodes), and each stochastic node's noise slot
        self._uids: list[dict[int, int]] = []
        self._noise_slot: list[dict[int, int]] = []
        for g in self.graphs:
            uids: dict[int, int] = {}
            seen: dict[tuple[Any, ...], int] = {}
            for i in sorted(g.active()):
                node = g.nodes[i]
                base = (node.op, tuple(uids[a] for a in node.args))
                occurrence = seen.get(base, 0)
                seen[base] = occurrence + 1
                key = (*base, occurrence)
                uid = uid_of.get(key)
                if uid is None:
                    uid = uid_of[key] = len(self._nodes)
                    args = [self._nodes[u] for u in base[1]]
                    canon = hashlib.sha1(repr((node.op, [a.canon for a in args],
                                               occurrence)).encode()).hexdigest()
                    self._nodes.append(_Node(node.op, base[1],
                                             1 + max((a.depth for a in args), default=-1),
                                             canon))
                uids[i] = uid
            self._uids.append(uids)
            stochastic = sorted(i for i in g.active() if g.nodes[i].op in pset.ops
                                and pset.ops[g.nodes[i].op].stochastic)
            self._noise_slot.append({uids[i]: k for k, i in enumerate(stochastic)})
        self.noise_counts = [len(s) for s in self._noise_slot]
        self.n_noise = max(self.noise_counts)
        self._passes = {o: self._plan(o) for o in pset.output_names}
        self._masks: dict[tuple[frozenset[int], torch.device], torch.Tensor] = {}

    @property
    def n_slots(self) -> int:
        """K x S."""
        return len(self.graphs) * self.seeds

    def _plan(self, output: str) -> tuple[list[int], dict[int, frozenset[int]], list[int]]:
        """For one output: its distinct nodes in canonical order, the graphs that hold each,
        and each graph's output node."""
        holders: dict[int, set[int]] = {}
        outs = []
        for k, g in enumerate(self.graphs):
            for i in g.active(output):
                holders.setdefault(self._uids[k][i], set()).add(k)
            outs.append(self._uids[k][g.nodes[g.output_indices[output]].args[0]])
        order = sorted(holders, key=lambda u: (self._nodes[u].depth, self._nodes[u].canon))
        return order, {u: frozenset(h) for u, h in holders.items()}, outs

    def _mask(self, graphs: frozenset[int], device: torch.device) -> torch.Tensor:
        """``[K * S, 1, 1]``: True on the slots of ``graphs``."""
        got = self._masks.get((graphs, device))
        if got is None:
            flags = torch.tensor([k in graphs for k in range(len(self.graphs))], device=device)
            got = self._masks[(graphs, device)] = \
                flags.repeat_interleave(self.seeds).view(-1, 1, 1)
        return got

    # ------------------------------------------------------------------ evaluation
    def loss(self, output: str, nets: Networks, batch: LossInputs,
             noise: torch.Tensor | None) -> torch.Tensor:
        """One loss per slot ``[K * S]``: the mean over the last two dims of each slot's own
        graph's output.

        Args:
            output: ``policy_loss`` or ``critic_loss``.
            nets: Stacked networks over the K x S slots.
            batch: Minibatch ``[K * S, B, d]`` per field.
            noise: ``[K * S, n_noise, B, A]``: slot ``k * S + s`` reads its first
                ``noise_counts[k]`` rows.
        """
        order, holders, outs = self._passes[output]
        K = len(self.graphs)
        everyone = frozenset(range(K))
        ctx = EvalContext(nets, batch, None)
        vals: dict[int, Any] = {}
        masked: dict[tuple[int, int, bool], Any] = {}
        pset = self._pset
        for u in order:
            node = self._nodes[u]
            spec = pset.inputs.get(node.name)
            if spec is not None:
                vals[u] = spec.get(ctx)
                continue
            op = pset.ops[node.name]
            held = holders[u]
            if held == everyone:
                args = [vals[a] for a in node.args]
            else:
                m = self._mask(held, batch.s.device)
                zero = any(k in self._network_kinds for k in op.in_kinds)
                args = [self._masked(ctx, vals[a], m, zero, masked) for a in node.args]
            if op.stochastic:
                ctx.noise, ctx.slot = self._noise_of(u, noise, held), 0
            vals[u] = op.fn(ctx, *args) if op.context else op.fn(*args)
        per_out: dict[int, torch.Tensor] = {}
        for u in outs:
            if u not in per_out:
                per_out[u] = vals[u].mean(dim=(-2, -1))
        if len(per_out) == 1:
            return next(iter(per_out.values()))
        total: torch.Tensor | None = None
        device = batch.s.device
        for u, value in per_out.items():
            owners = frozenset(k for k, o in enumerate(outs) if o == u)
            part = torch.where(self._mask(owners, device).view(-1), value, 0.0)
            total = part if total is None else total + part
        assert total is not None
        return total

    def _masked(self, ctx: EvalContext, value: Any, m: torch.Tensor, zero: bool,
                cache: dict[tuple[int, int, bool], Any]) -> Any:
        """``value`` passed on only at the slots of ``m`` (see the module docstring): a
        tensor as ``where(m, x, x.detach())`` (or ``0`` with ``zero``), a tuple of tensors
        field by field, anything else (a network) as it is. One object per (value, mask),
        and a sampled action's masked copy keeps its own density (``ctx.sampled``) under the
        masked copy of the distribution it was drawn from (the sample may have drawn from a
        masked copy itself: ``cache`` also maps each copy back to its original)."""
        key = (id(value), id(m), zero)
        got = cache.get(key)
        if got is not None:
            return got
        if isinstance(value, torch.Tensor):
            out: Any = torch.where(m, value, 0.0 if zero else value.detach())
        elif isinstance(value, tuple) and all(isinstance(v, torch.Tensor) for v in value):
            out = type(value)(*(torch.where(m, v, 0.0 if zero else v.detach())
                                for v in value))
        else:
            return value
        cache[key] = out
        cache[(id(out), -1, False)] = value  # where it came from
        known = ctx.sampled.get(id(value))
        if known is not None:  # the density under the distribution as log_prob gets it
            dist = cache.get((id(known[0]), -1, False), known[0])
            ctx.sampled[id(out)] = (self._masked(ctx, dist, m, zero, cache),
                                    self._masked(ctx, known[1], m, zero, cache))
        return out

    def _noise_of(self, u: int, noise: torch.Tensor | None,
                  held: frozenset[int]) -> torch.Tensor | None:
        """``[K * S, 1, B, A]``: each slot's noise row for stochastic node ``u`` (its own
        graph's slot for it; row 0 where its graph does not hold ``u``)."""
        if noise is None:
            return None
        rows = [self._noise_slot[k].get(u, 0) if k in held else 0
                for k in range(len(self.graphs))]
        if len(set(rows)) == 1:
            return noise[:, rows[0]:rows[0] + 1]
        index = torch.tensor(rows, device=noise.device).repeat_interleave(self.seeds)
        return noise[torch.arange(self.n_slots, device=noise.device), index].unsqueeze(1)

    def policy_loss(self, nets: Networks, batch: LossInputs,
                    noise: torch.Tensor | None) -> torch.Tensor:
        return self.loss("policy_loss", nets, batch, noise)

    def critic_loss(self, nets: Networks, batch: LossInputs,
                    noise: torch.Tensor | None) -> torch.Tensor:
        return self.loss("critic_loss", nets, batch, noise)


def compile_batch(graphs: Sequence[LossGraph], seeds: int) -> CompiledBatch:
    """Compile K actor-critic graphs for K x ``seeds`` stacked agents (:class:`CompiledBatch`)."""
    return CompiledBatch(graphs, seeds)


__all__ = ["CompiledBatch", "compile_batch"]
