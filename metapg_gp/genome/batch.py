"""K loss graphs compiled into one batched function over K x S stacked agents (docs/design.md
"Many candidates in one lockstep").

The lockstep trainer stacks S seeds of one graph; :class:`CompiledBatch` stacks K graphs as
well, slot ``k * S + s`` being graph ``k`` with seed ``s``. The graphs become one DAG: a node
is identified by its structure (op, arguments, and how many identical nodes come before it
in its graph, so a second ``sample`` of one distribution stays a second draw). A node is
computed once, on the slots of the graphs that hold it (its *holders*), as one kernel over
those slots, and a consumer held by fewer graphs reads its holders' rows (a view when they
are contiguous, a gather otherwise). Nodes that the K mutants of one warm start share run
once for all of them; the networks run once per distinct call, on their callers' slots.

**Independence from batch-mates.** A slot's values and gradients are those its graph gives
alone, bit for bit (``tests/test_batch.py``):

- every op works on the last two axes, each slot on its own, and torch's kernels give a slot
  the same result whatever the stack's size and the slot's place in it (the one exception
  found, a one-row critic gradient with one seed, is made contiguous in
  :mod:`metapg_gp.train.mlp`);
- no slot ever computes another graph's node, so nothing, finite or not, flows from a
  batch-mate into what a slot trains;
- nodes run in a canonical order (by depth, then a hash of their structure) that does not
  depend on the batch, so the autograd engine sums a node's gradient contributions in the
  same order alone and in any batch;
- noise is each slot's own (its graph's draws, in its graph's order), and ``log_prob`` of a
  sampled action under its own distribution reuses the sample's density as alone.

The lockstep trainer compiles every graph this way (K = 1 included), so a candidate trained
alone and in a batch run the same code. Networks must offer ``restrict(rows)``, the same
networks on a subset of the slots (:class:`~metapg_gp.train.stacked.StackedNetworks`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from metapg_gp.genome.graph import GraphError, LossGraph
from metapg_gp.language.nets import EvalContext, LossInputs

Holders = tuple[int, ...]
"""The graphs (sorted indices) a node is computed for."""
Rows = slice | torch.Tensor
"""Rows of a stacked tensor: a slice (a view) or an index tensor (a gather)."""


@dataclass(frozen=True)
class _Node:
    """One distinct node of the batch: its op (or input name), argument uids, depth and a
    structural hash (the canonical order)."""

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
        self._nodes: list[_Node] = []
        uid_of: dict[tuple[Any, ...], int] = {}
        self._uids: list[dict[int, int]] = []  # per graph: active node index -> uid
        self._noise_slot: list[dict[int, int]] = []  # per graph: stochastic uid -> its slot
        for g in self.graphs:
            uids: dict[int, int] = {}
            seen: dict[tuple[Any, ...], int] = {}
            for i in sorted(g.active()):
                node = g.nodes[i]
                base = (node.op, tuple(uids[a] for a in node.args))
                occurrence = seen.get(base, 0)
                seen[base] = occurrence + 1
                uid = uid_of.get((*base, occurrence))
                if uid is None:
                    uid = uid_of[(*base, occurrence)] = len(self._nodes)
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
        self._rows: dict[tuple[Holders, Holders, torch.device], Rows] = {}

    @property
    def n_slots(self) -> int:
        """K x S."""
        return len(self.graphs) * self.seeds

    def _plan(self, output: str) -> tuple[list[int], dict[int, Holders], list[int]]:
        """For one output: its distinct nodes in canonical order, the graphs that hold each,
        and each graph's output node."""
        holders: dict[int, set[int]] = {}
        outs = []
        for k, g in enumerate(self.graphs):
            for i in g.active(output):
                holders.setdefault(self._uids[k][i], set()).add(k)
            outs.append(self._uids[k][g.nodes[g.output_indices[output]].args[0]])
        order = sorted(holders, key=lambda u: (self._nodes[u].depth, self._nodes[u].canon))
        return order, {u: tuple(sorted(h)) for u, h in holders.items()}, outs

    def rows(self, parent: Holders, child: Holders, device: torch.device) -> Rows:
        """The rows of ``child``'s slots in a stack of ``parent``'s slots (``child`` a subset):
        a slice when they are contiguous, else an index tensor."""
        key = (parent, child, device)
        got = self._rows.get(key)
        if got is None:
            S = self.seeds
            pos = [parent.index(k) for k in child]
            if pos == list(range(pos[0], pos[0] + len(pos))):
                got = slice(pos[0] * S, (pos[-1] + 1) * S)
            else:
                got = torch.tensor([p * S + s for p in pos for s in range(S)], device=device)
            self._rows[key] = got
        return got

    # ------------------------------------------------------------------ evaluation
    def loss(self, output: str, nets: Any, batch: LossInputs,
             noise: torch.Tensor | None) -> torch.Tensor:
        """One loss per slot ``[K * S]``: the mean over the last two dims of each slot's own
        graph's output.

        Args:
            output: ``policy_loss`` or ``critic_loss``.
            nets: Stacked networks over the K x S slots, with ``restrict(rows)``.
            batch: Minibatch ``[K * S, B, d]`` per field.
            noise: ``[K * S, n_noise, B, A]``: slot ``k * S + s`` reads its first
                ``noise_counts[k]`` rows.
        """
        order, holders, outs = self._passes[output]
        every: Holders = tuple(range(len(self.graphs)))
        device = batch.s.device
        pset = self._pset
        run = _Run(self, EvalContext(nets, batch, None), every, device)
        for u in order:
            node = self._nodes[u]
            held = holders[u]
            spec = pset.inputs.get(node.name)
            if spec is not None:  # inputs: every slot
                run.put(u, every, spec.get(run.ctx))
                continue
            op = pset.ops[node.name]
            args = [run.get(a, held) for a in node.args]
            if op.stochastic:
                run.ctx.noise, run.ctx.slot = self._noise_of(u, noise, held), 0
            run.put(u, held, op.fn(run.ctx, *args) if op.context else op.fn(*args))
        losses = [run.get(outs[k], (k,)) for k in range(len(self.graphs))] if len(every) > 1 \
            else [run.get(outs[0], every)]
        means = [v.mean(dim=(-2, -1)) for v in losses]
        return means[0] if len(means) == 1 else torch.cat(means)

    def _noise_of(self, u: int, noise: torch.Tensor | None,
                  held: Holders) -> torch.Tensor | None:
        """``[len(held) * S, 1, B, A]``: the noise row of stochastic node ``u`` of each of
        its slots (its own graph's slot for it)."""
        if noise is None:
            return None
        S, every = self.seeds, tuple(range(len(self.graphs)))
        picks = [self._noise_slot[k][u] for k in held]
        rows = self.rows(every, held, noise.device)
        if len(set(picks)) == 1 and isinstance(rows, slice):
            return noise[rows, picks[0]:picks[0] + 1]
        index = torch.tensor([k * S + s for k in held for s in range(S)], device=noise.device)
        which = torch.tensor(picks, device=noise.device).repeat_interleave(S)
        return noise[index, which].unsqueeze(1)

    def policy_loss(self, nets: Any, batch: LossInputs,
                    noise: torch.Tensor | None) -> torch.Tensor:
        return self.loss("policy_loss", nets, batch, noise)

    def critic_loss(self, nets: Any, batch: LossInputs,
                    noise: torch.Tensor | None) -> torch.Tensor:
        return self.loss("critic_loss", nets, batch, noise)


class _Run:
    """The values of one pass: each node's value on its holders' slots, and its restriction
    to fewer graphs made once (``ctx.sampled`` follows a sampled action into every
    restriction, with its distribution restricted alike, so ``log_prob`` finds it)."""

    def __init__(self, batch: CompiledBatch, ctx: EvalContext, every: Holders,
                 device: torch.device) -> None:
        self.batch, self.ctx, self.every, self.device = batch, ctx, every, device
        self.values: dict[tuple[int, Holders], Any] = {}
        self.holders: dict[int, Holders] = {}
        self.origin: dict[int, tuple[Any, Holders]] = {}  # id(restricted) -> (value, from)
        self.nets: dict[Holders, Any] = {every: ctx.nets}

    def put(self, u: int, held: Holders, value: Any) -> None:
        self.values[(u, held)] = value
        self.holders[u] = held

    def get(self, u: int, held: Holders) -> Any:
        """Node ``u``'s value on the slots of ``held`` (a subset of its holders)."""
        got = self.values.get((u, held))
        if got is None:
            got = self.values[(u, held)] = self._restrict(u, held)
        return got

    def _restrict(self, u: int, held: Holders) -> Any:
        name = self.batch._nodes[u].name
        spec = self.batch._pset.inputs.get(name)
        if spec is not None and spec.shape is None:  # a network: its slots' networks
            return spec.get(EvalContext(self._nets(held), self.ctx.batch, None))
        return self._restrict_value(self.values[(u, self.holders[u])], self.holders[u], held)

    def _restrict_value(self, value: Any, parent: Holders, held: Holders) -> Any:
        rows = self.batch.rows(parent, held, self.device)
        if isinstance(value, torch.Tensor):
            out: Any = value[rows] if isinstance(rows, slice) else value.index_select(0, rows)
        else:  # a tuple of tensors (a distribution's parameters)
            out = type(value)(*(v[rows] if isinstance(rows, slice) else v.index_select(0, rows)
                                for v in value))
        self.origin[id(out)] = (value, parent)
        known = self.ctx.sampled.get(id(value))
        if known is not None:  # its density, under its distribution restricted the same way
            dist, lp = known
            src, src_from = self.origin.get(id(dist), (dist, parent))
            self.ctx.sampled[id(out)] = (self._dist_on(src, src_from, held),
                                         self._restrict_value(lp, parent, held))
        return out

    def _dist_on(self, dist: Any, parent: Holders, held: Holders) -> Any:
        """The restriction of ``dist`` to ``held`` that consumers get (the same object)."""
        for (u, h), v in self.values.items():
            if v is dist and h == parent:
                return self.get(u, held)
        return self._restrict_value(dist, parent, held)

    def _nets(self, held: Holders) -> Any:
        got = self.nets.get(held)
        if got is None:
            nets: Any = self.ctx.nets  # networks with restrict(rows) (the module docstring)
            got = self.nets[held] = nets.restrict(self.batch.rows(self.every, held,
                                                                  self.device))
        return got


def compile_batch(graphs: Sequence[LossGraph], seeds: int) -> CompiledBatch:
    """Compile K actor-critic graphs for K x ``seeds`` stacked agents (:class:`CompiledBatch`)."""
    return CompiledBatch(graphs, seeds)


__all__ = ["CompiledBatch", "Holders", "compile_batch"]
