"""Does the warm start pass a budget's hurdle on every seed? The hurdle's calibration
(``metapg bench hurdle``; App. A "Hurdle evaluations").

Run: ``python benchmarks/bench_hurdle.py`` (three lengths of the quick hurdle on 8 seeds,
~2 CPU-minutes).

# what is measured
The loss ``loss`` (default the warm start, SAC) trained on the hurdle env of ``budget`` (its
networks, hyperparameters and protocol) on each of ``seeds`` hurdle-like seeds (the hurdle's own
seed is the first) for each of ``episodes`` training lengths, then scored as the hurdle scores
(mean normalized return over its evaluation episodes on the training config). Printed: each
seed's score per length, the minimum and how many seeds fall below the hurdle's threshold.
The seeds train together in one lockstep, which gives each seed the bits it has alone
(docs/design.md "Many candidates in one lockstep"). A hurdle that rejects the warm start on
some seed would reject the search's starting point on another hurdle seed or on other
numerics: its length should leave every seed above the threshold with room.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from benchmarks.settings import command, parse_settings


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    budget: str = "quick"
    """the budget whose hurdle is calibrated"""
    loss: str = "sac"
    """zoo loss (the warm start)"""
    episodes: tuple[int, ...] = (40, 50, 60)
    """training lengths of the hurdle to compare"""
    seeds: int = 8
    """hurdle-like seeds: the hurdle's first seed and the ones after it"""


def measure(args: Args) -> list[dict[str, Any]]:
    import dataclasses as dc

    from metapg_gp.scoring import fitness
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.scoring.training import (
        CPUDeadline,
        hurdle_spec,
        normalized_grid,
        train_lockstep,
    )
    from metapg_gp.zoo import get_loss

    hurdle = get_budget(args.budget).hurdle
    if hurdle is None:
        raise SystemExit(f"error: budget {args.budget!r} has no hurdle")
    seeds = tuple(range(hurdle.seeds[0], hurdle.seeds[0] + args.seeds))
    out = []
    for eps in args.episodes:
        h = dc.replace(hurdle, train_episodes=eps, seeds=seeds)
        spec, hp = hurdle_spec(h, None)
        start = time.process_time()
        run = train_lockstep([get_loss(args.loss)], spec, seeds, eps, hp, "cpu",
                             CPUDeadline(None), 1)[0]
        norm = normalized_grid(run.policy, spec, [spec.config()], h.eval_episodes, seeds)
        scores = [float(x) for x in fitness.f_perf(norm[:, 0])]
        out.append({"episodes": eps, "seeds": list(seeds), "scores": scores,
                    "threshold": h.threshold, "below": sum(x < h.threshold for x in scores),
                    "cpu_s": time.process_time() - start})
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_settings(Args, argv, __doc__)
    rows = measure(args)
    print(f"{args.loss} on the hurdle of budget {args.budget} (threshold "
          f"{rows[0]['threshold']}), seeds {rows[0]['seeds'][0]}..{rows[0]['seeds'][-1]}")
    for r in rows:
        print(f"{r['episodes']:>4} episodes: " + " ".join(f"{x:.2f}" for x in r["scores"])
              + f"  min {min(r['scores']):.2f}, {r['below']} of {len(r['scores'])} below the "
                f"threshold ({r['cpu_s']:.0f} CPU-s)")
    print(f"command: {command('bench_hurdle', args)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
