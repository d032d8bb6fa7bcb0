"""Library code changes no global state: torch's RNG and thread count, matplotlib's backend,
the process environment and glibc's allocator stay as they were."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile


def test_library_changes_no_global_state() -> None:
    """In a fresh interpreter: building the language, plotting, dm_control envs and a
    lockstep trainer leave torch's RNG and thread count, matplotlib's backend, the process
    environment and glibc's allocator as they were."""
    code = """
import os, matplotlib, torch
matplotlib.use("svg")
torch.manual_seed(123); state = torch.get_rng_state(); threads = torch.get_num_threads()
env = dict(os.environ)
from primitives.actor_critic import build_actor_critic_set
build_actor_critic_set()
from metapg_gp.reports.plots import plot_perturbations
plot_perturbations({"a": {"p": {"values": [1, 2], "mean": [0.1, 0.2], "std": [0, 0]}}},
                   os.path.join(os.environ["OUT"], "x.png"))
from metapg_gp.envs import get_env
get_env("cartpole").make(seed=0)
from metapg_gp.train import runtime
from metapg_gp.train.lockstep import LockstepTrainer
from metapg_gp.train.hyperparams import SACHyperparams
t = LockstepTrainer("sac", lambda s: get_env("pendulum").make(seed=s), [0],
                    SACHyperparams(hidden=(8,), learning_starts=5, batch_size=4))
t.train(8)
assert torch.equal(torch.get_rng_state(), state), "torch RNG changed"
assert torch.get_num_threads() == threads, "thread count changed"
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
assert dict(os.environ) == env, set(os.environ.items()) ^ set(env.items())
assert runtime.tune_malloc.cache_info().currsize == 0, "malloc tuned by default"
print("clean")
"""
    with tempfile.TemporaryDirectory() as out:
        env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              env={**env, "OUT": out}, timeout=300)
    assert proc.returncode == 0 and "clean" in proc.stdout, proc.stderr
