"""What names an evaluation and a graph in a run (docs/design.md "Store and resume").

An evaluation's key is (fingerprint, env, seeds, budget, evaluator): two graphs with the same
gradient fingerprint (App. B) evaluated on the same env, seeds, budget and evaluator share one
record (paper Sec. 3.3, "Hashing"). A graph rejected before training is keyed by the content
hash of its JSON instead (``invalid:<graph hash>``).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence


def graph_hash(graph_json: str) -> str:
    """Content hash of a graph's JSON (identity for humans, App. B uses gradients instead)."""
    return hashlib.sha256(graph_json.encode()).hexdigest()


def eval_key(fingerprint: str, env: str, seeds: Sequence[int], budget: str,
             evaluator: str) -> str:
    """Cache key of one evaluation (paper Sec. 3.3, "Hashing").

    Args:
        fingerprint: Gradient digest (App. B), or a baseline's name.
        env: Env name.
        seeds: The seed set.
        budget: Budget name.
        evaluator: Evaluator signature (import path and options).
    """
    return f"{fingerprint}|{env}|{','.join(map(str, seeds))}|{budget}|{evaluator}"


def key_fingerprint(key: str) -> str:
    """The fingerprint part of an :func:`eval_key` (the whole key of an ``invalid:`` one)."""
    return key.split("|", 1)[0]


__all__ = ["eval_key", "graph_hash", "key_fingerprint"]
