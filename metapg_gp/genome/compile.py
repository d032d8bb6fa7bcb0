"""Compile a graph into a pure torch function (docs/design.md "Compile and train").

:class:`CompiledGraph` walks the DAG once to fix the evaluation order of each output's active
nodes; evaluating it runs only those nodes (no string ``eval``) on a language-defined context.
:class:`CompiledLoss` is the actor-critic language's compiled form: a pure function of
(networks, batch, noise), so the SB3 subclass calls it on modules and the lockstep trainer on
stacked parameters. All operations are polymorphic in leading dimensions.
"""

from __future__ import annotations

from typing import Any

import torch

from metapg_gp.genome.graph import GraphError, LossGraph
from metapg_gp.language.nets import EvalContext, LossInputs, Networks


class CompiledGraph:
    """Any language's graph as a function of an evaluation context.

    Args:
        graph: A consistent graph.

    Raises:
        GraphError: when the graph is inconsistent.
    """

    def __init__(self, graph: LossGraph) -> None:
        errors = graph.errors()
        if errors:
            raise GraphError(f"inconsistent graph: {errors[0]}")
        self.graph = graph
        self._pset = graph.pset
        self._order = {o: sorted(graph.active(o)) for o in self._pset.output_names}
        self._out_arg = {o: graph.nodes[i].args[0] for o, i in graph.output_indices.items()}
        stochastic = sorted(i for i in graph.active()
                            if graph.nodes[i].op in self._pset.ops
                            and self._pset.ops[graph.nodes[i].op].stochastic)
        self._slot = {i: k for k, i in enumerate(stochastic)}
        self.n_noise = len(stochastic)

    def values(self, output: str, ctx: Any) -> dict[int, Any]:
        """Values of the active nodes of one output, by node index.

        Args:
            output: An output name of the language.
            ctx: The language's evaluation context (what inputs and context-aware ops read);
                stochastic ops read their noise slot from ``ctx.slot``.
        """
        pset, nodes = self._pset, self.graph.nodes
        vals: dict[int, Any] = {}
        for i in self._order[output]:
            node = nodes[i]
            spec = pset.inputs.get(node.op)
            if spec is not None:
                vals[i] = spec.get(ctx)
                continue
            op = pset.ops[node.op]
            args = [vals[a] for a in node.args]
            if op.context:
                if op.stochastic:
                    ctx.slot = self._slot[i]
                vals[i] = op.fn(ctx, *args)
            else:
                vals[i] = op.fn(*args)
        return vals

    def output(self, output: str, ctx: Any) -> Any:
        """The value an output node points at."""
        return self.values(output, ctx)[self._out_arg[output]]


class CompiledLoss(CompiledGraph):
    """The two losses of an actor-critic graph as torch functions.

    Attributes:
        graph: The source graph.
        n_noise: Number of noise slots (active ``sample`` nodes, in node order). Each sample
            node draws its own noise; both passes of one update must get the same tensor.
    """

    def noise(self, batch_shape: tuple[int, ...], batch_size: int, act_dim: int, *,
              generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32,
              device: torch.device | str = "cpu") -> torch.Tensor:
        """Fresh standard-normal noise ``[*batch_shape, n_noise, B, A]``."""
        return torch.randn(*batch_shape, self.n_noise, batch_size, act_dim, generator=generator,
                           dtype=dtype, device=device)

    def loss(self, output: str, nets: Networks, batch: LossInputs,
             noise: torch.Tensor | None) -> torch.Tensor:
        """One loss (``policy_loss`` or ``critic_loss``): mean over the last two dims."""
        return self.output(output, EvalContext(nets, batch, noise)).mean(dim=(-2, -1))

    def policy_loss(self, nets: Networks, batch: LossInputs,
                    noise: torch.Tensor | None) -> torch.Tensor:
        return self.loss("policy_loss", nets, batch, noise)

    def critic_loss(self, nets: Networks, batch: LossInputs,
                    noise: torch.Tensor | None) -> torch.Tensor:
        return self.loss("critic_loss", nets, batch, noise)

    def __call__(self, nets: Networks, batch: LossInputs,
                 noise: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Both losses ``(policy, critic)`` on the same networks (for checks and hashing)."""
        return self.policy_loss(nets, batch, noise), self.critic_loss(nets, batch, noise)

    def loss_values(self, output: str, nets: Networks, batch: LossInputs,
                    noise: torch.Tensor | None) -> dict[int, Any]:
        """Values of the active nodes of one loss, by node index (tests, inspection)."""
        return self.values(output, EvalContext(nets, batch, noise))


def compile_graph(graph: LossGraph) -> CompiledLoss:
    """Compile an actor-critic ``graph``; raises GraphError when it is inconsistent."""
    return CompiledLoss(graph)
