"""Training checkpoints: a lockstep run that is stopped part-way resumes where it stopped.

A row of the paper protocol trains 10 seeds for hours in one process (the lockstep trainer);
a session or a machine that ends before it finishes would lose all of it. :func:`save` writes
the whole :class:`~metapg_gp.train.lockstep.LockstepTrainer` (it pickles whole: networks, Adam
moments, replay buffers, random streams, environments, curves) with an ``identity`` (what is
being trained: graph fingerprint, env, seeds, budget, protocol, hyperparameters, steps) and
``meta`` (what the caller wants back, e.g. the CPU seconds spent so far); :func:`load` gives
them back only when the identity matches, so a checkpoint can never continue a different run.

Files are written to a temporary name and renamed, so a kill mid-write leaves the previous
checkpoint. They are scratch: the evaluation that wrote one deletes it once its training has
ended (:func:`remove`), and a file that cannot be read is ignored (training starts over).
An environment must pickle with its state: dm_control's (the RWRL suites) and gymnasium's
classic control envs do; gymnasium's MuJoCo envs (Ant, Humanoid) unpickle as fresh envs
(EzPickle), so :func:`save` refuses them and their training runs without checkpoints.
torch's own serializer is used because it keeps tensors that share storage (the stacked
parameters and their detached views, the buffer and its batch views) shared.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import torch
from gymnasium.utils import EzPickle

from metapg_gp.train.lockstep import LockstepTrainer
from metapg_gp.train.runtime import headless

FORMAT = "metapg-train-checkpoint/1"


def save(trainer: LockstepTrainer, path: str | Path, identity: dict[str, Any],
         meta: dict[str, Any] | None = None) -> None:
    """Write ``trainer`` with its ``identity`` and ``meta`` to ``path`` (atomically).

    Raises:
        Exception: whatever pickling raises for an environment that does not pickle
            (callers that can train on without checkpoints catch it).
    """
    lossy = _rebuilt_on_unpickling(trainer.envs.envs)
    if lossy:
        raise TypeError(f"{lossy} pickles as its constructor arguments (gymnasium's EzPickle): "
                        "its simulator state would not survive a checkpoint")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        torch.save({"format": FORMAT, "identity": identity, "meta": dict(meta or {}),
                    "trainer": trainer}, tmp)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _rebuilt_on_unpickling(envs: Any) -> str | None:
    """The name of the first env in ``envs`` (through wrappers and vector envs) that unpickles
    as a fresh env, losing its state (gymnasium's MuJoCo envs do), or None."""
    todo, seen = list(envs), set()
    while todo:
        env = todo.pop()
        if id(env) in seen:
            continue
        seen.add(id(env))
        if isinstance(env, EzPickle):
            return type(env).__name__
        todo.extend(getattr(env, "envs", None) or [])
        inner = getattr(env, "env", None)
        if inner is not None:
            todo.append(inner)
    return None


def load(path: str | Path, identity: dict[str, Any]
         ) -> tuple[LockstepTrainer, dict[str, Any]] | None:
    """The trainer and meta saved at ``path`` for ``identity``; None when there is no file,
    it cannot be read, or it holds another run."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with headless():  # unpickling a dm_control env imports dm_control (its renderer too)
            data = torch.load(path, weights_only=False)  # our own scratch file, never downloaded
    except Exception:  # noqa: BLE001 - an unreadable checkpoint only means starting over
        return None
    if (not isinstance(data, dict) or data.get("format") != FORMAT
            or data.get("identity") != identity
            or not isinstance(data.get("trainer"), LockstepTrainer)):
        return None
    return data["trainer"], dict(data.get("meta") or {})


def remove(path: str | Path | None) -> None:
    """Delete the checkpoint at ``path`` (if any)."""
    if path is not None:
        with contextlib.suppress(FileNotFoundError):
            Path(path).unlink()


class Checkpoint:
    """One evaluation's checkpoint file and the identity it must match; records whether
    training resumed from it and why saving stopped (an env that does not pickle: training
    goes on without checkpoints)."""

    def __init__(self, path: str | Path, identity: dict[str, Any]) -> None:
        self.path, self.identity = Path(path), identity
        self.resumed_at: int | None = None
        self.off: str | None = None

    def load(self) -> tuple[LockstepTrainer, dict[str, Any]] | None:
        found = load(self.path, self.identity)
        if found is not None:
            self.resumed_at = int(found[1]["done"])
        return found

    def save(self, trainer: LockstepTrainer, done: int, cpu_s: float) -> None:
        if self.off is not None:
            return
        try:
            save(trainer, self.path, self.identity, {"done": done, "cpu_s": cpu_s})
        except Exception as exc:  # noqa: BLE001 - train on without checkpoints
            self.off = f"{type(exc).__name__}: {exc}"

    def remove(self) -> None:
        remove(self.path)

    def notes(self) -> dict[str, Any]:
        """What the record says about checkpointing (nothing when it changed nothing)."""
        out: dict[str, Any] = {}
        if self.resumed_at is not None:
            out["resumed_at_step"] = self.resumed_at
        if self.off is not None:
            out["checkpoint_off"] = self.off
        return out
