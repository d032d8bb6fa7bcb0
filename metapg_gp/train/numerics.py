"""Which numerics produced a record: the package version, the git commit and a *numerics
fingerprint* (docs/design.md "Seeds and determinism"; the reproducibility issue, item 1).

Two versions of the code can train the same loss on the same seeds to different scores: a
change of kernel, of summation order or of an optimizer's fused path changes the last bits
of an update, and RL training turns those into different trajectories (a seed's f_perf
moved from 0.927 to 0.711 between two commits). The numerics fingerprint names the bits of
training: the hash of the parameters after a fixed, tiny, deterministic lockstep training
(:data:`PROBE_UPDATES` updates of SAC, 64x64 networks, 2 seeds, on synthetic transitions,
one thread), computed once per process in well under a second. Two records with the same
fingerprint were trained by the same numerics; different ones are from different code, torch
or CPU kernels, and are not paired. It does not cover the environments or the evaluation
(their code changes rarely, and changes of them show in the scores themselves).
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
from pathlib import Path
from typing import Any

import torch

PROBE_UPDATES = 20
"""Updates of the probe training."""
UNKNOWN = "unknown"
"""The numerics of a record written before records carried stamps."""


@functools.cache
def numerics_fingerprint() -> str:
    """The numerics fingerprint of this process's training code (10 hex digits; cached)."""
    from metapg_gp.genome.batch import compile_batch
    from metapg_gp.language.nets import LossInputs
    from metapg_gp.train import runtime
    from metapg_gp.train.hyperparams import SACHyperparams
    from metapg_gp.train.learner import LockstepLearner
    from metapg_gp.train.stacked import StackedParams
    from metapg_gp.zoo import get_loss

    n, S, A, B = 2, 3, 1, 64
    gen = torch.Generator().manual_seed(20261225)
    hp = SACHyperparams(hidden=(64, 64), batch_size=B)
    with runtime.torch_threads(1):
        runtime.flush_denormal(True)
        try:
            params = StackedParams.init([torch.Generator().manual_seed(s) for s in range(n)],
                                        S, A, hidden=hp.hidden)
            loss = compile_batch([get_loss("sac")], n)
            learner = LockstepLearner(loss, params, hp)
            for _ in range(PROBE_UPDATES):
                batch = LossInputs(s=torch.randn(n, B, S, generator=gen),
                                   a=torch.rand(n, B, A, generator=gen) * 2 - 1,
                                   r=torch.randn(n, B, 1, generator=gen),
                                   s_next=torch.randn(n, B, S, generator=gen),
                                   gamma=torch.full((n, B, 1), 0.99))
                learner.update(batch, torch.randn(n, loss.n_noise, B, A, generator=gen))
        finally:
            runtime.flush_denormal(False)
    digest = hashlib.sha256()
    for name in ("actor", "critic", "target"):
        digest.update(params.flat[name].detach().numpy().tobytes())
    return digest.hexdigest()[:10]


@functools.cache
def git_commit() -> str | None:
    """The commit of the checkout the package is imported from (``+`` when files differ
    from it), or None outside a git checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root,
                              capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                "--", "metapg_gp", "primitives"], cwd=root,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+" if dirty.stdout.strip() else "")


def stamp() -> dict[str, Any]:
    """What every evaluation record carries in ``extra["stamp"]``: ``version``, ``commit``
    (None outside a checkout) and ``numerics``."""
    from metapg_gp import __version__

    return {"version": __version__, "commit": git_commit(), "numerics": numerics_fingerprint()}


def numerics_of(extra: dict[str, Any]) -> str:
    """The numerics fingerprint a record's ``extra`` names (:data:`UNKNOWN` for records
    written before stamps)."""
    s = extra.get("stamp")
    return str(s.get("numerics", UNKNOWN)) if isinstance(s, dict) else UNKNOWN


__all__ = ["PROBE_UPDATES", "UNKNOWN", "git_commit", "numerics_fingerprint", "numerics_of",
           "stamp"]
