"""How much margin do the test suite's Pendulum learning checks have?

# what is measured
The two slow learning checks (``tests/test_train_sb3.py::test_evolved_sac_learns_pendulum``
and ``tests/test_lockstep.py::test_lockstep_three_seeds_learn_pendulum``) train SAC on Gym
Pendulum with the paper's settings (reward scale 5, learning from step 1,000) for ``steps``
environment steps and require a mean deterministic return above -400 over 10 episodes (a
random policy scores about -1,200). This script runs both trainers at the checks' settings,
with ``steps`` and ``hidden`` as given, on ``seeds``, and prints each seed's mean return (the
checks' own evaluation functions) and the CPU seconds of each training run, so that a shorter
check is chosen from measured returns, not guessed.

Run: ``python benchmarks/learning_margin.py`` (the checks' settings: 8,000 steps, 256 x 256;
about 8 CPU-minutes).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from benchmarks.settings import command, parse_settings
from metapg_gp.train.runtime import torch_threads


@dataclass
class Args:
    """Settings."""

    steps: int = 8000
    """environment steps per training run"""
    hidden: tuple[int, ...] = (256, 256)
    """hidden layers of actor and critics"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """training seeds (the SB3 check trains seed 0; the lockstep check seeds 0, 1, 2 together)"""
    trainers: tuple[str, ...] = ("sb3", "lockstep")
    """sb3 (the EvolvedSAC subclass, one seed at a time) and/or lockstep (all seeds at once)"""


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry.

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).
    """
    args = parse_settings(Args, argv, __doc__)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_lockstep import mean_returns, pendulum  # the checks' own evaluation
    from test_train_sb3 import evaluate

    from metapg_gp.train.hyperparams import SACHyperparams
    from metapg_gp.train.lockstep import train_lockstep
    from metapg_gp.train.sb3 import EvolvedSAC

    print(f"Pendulum, {args.steps} steps, hidden {list(args.hidden)}; a check passes above -400")
    with torch_threads(1):
        if "sb3" in args.trainers:
            for seed in args.seeds:
                cpu = time.process_time()
                model = EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="sac", reward_scale=5.0,
                                   learning_starts=1000, batch_size=64, seed=seed, device="cpu",
                                   policy_kwargs={"net_arch": list(args.hidden)})
                model.learn(args.steps)
                print(f"  sb3 seed {seed}: mean return {evaluate(model):.1f}, "
                      f"{time.process_time() - cpu:.0f} CPU s", flush=True)
        if "lockstep" in args.trainers:
            cpu = time.process_time()
            hp = SACHyperparams(learning_starts=1000, reward_scale=5.0, hidden=args.hidden)
            res = train_lockstep("sac", pendulum, list(args.seeds), hp, total_steps=args.steps,
                                 threads=1)
            returns = mean_returns(res.policy, len(args.seeds))
            print(f"  lockstep seeds {list(args.seeds)}: mean returns "
                  f"{', '.join(f'{r:.1f}' for r in returns)}, "
                  f"{time.process_time() - cpu:.0f} CPU s", flush=True)
    print(f"\nre-run: {command('learning_margin', args)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
