"""Training checkpoints: a lockstep run continued from its pickle is the uninterrupted run bit
for bit; a checkpoint never continues another run; an evaluation interrupted part-way (in
process, and a real ``metapg reproduce`` killed with SIGKILL) resumes from its checkpoint to
the record an uninterrupted evaluation gives; envs that lose their state when pickled train on
without checkpoints."""

from __future__ import annotations

import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import pytest
import torch
from cli_helpers import kill_when
from tiny import tiny_budget

from metapg_gp.scoring import training as ev
from metapg_gp.scoring.budgets import get_budget
from metapg_gp.scoring.evaluate import evaluate
from metapg_gp.search.store import RunStore
from metapg_gp.status import Status
from metapg_gp.train import checkpoint
from metapg_gp.train.lockstep import LockstepTrainer

TINY = tiny_budget("tiny-ckpt")  # 600 training steps


def _trainer(graph: str = "sac", envs_per_seed: int = 1) -> LockstepTrainer:
    spec = get_budget("quick").spec("pendulum")
    hp = spec.hyperparams.with_(hidden=(16, 16), learning_starts=100,
                                envs_per_seed=envs_per_seed)
    return LockstepTrainer(graph, partial(ev.make_env, spec), [3, 4], hp,
                           buffer_capacity=1000, log_every=50)


def _same_state(a: LockstepTrainer, b: LockstepTrainer) -> None:
    pa, pb = a.learner.params, b.learner.params
    for x, y in zip([*pa.actor, *pa.critic, *pa.target], [*pb.actor, *pb.critic, *pb.target],
                    strict=True):
        assert torch.equal(x, y)
    for oa, ob in ((a.learner.actor_opt, b.learner.actor_opt),
                   (a.learner.critic_opt, b.learner.critic_opt)):
        for x, y in zip([*oa.exp_avg, *oa.exp_avg_sq], [*ob.exp_avg, *ob.exp_avg_sq],
                        strict=True):
            assert torch.equal(x, y)
    for i in range(len(a.seeds)):
        assert torch.equal(a.buffer.seed_rows(i), b.buffer.seed_rows(i))
    ra, rb = a.result(), b.result()
    assert ra.episode_returns == rb.episode_returns and ra.episode_ends == rb.episode_ends
    assert ra.diagnostics == rb.diagnostics and ra.updates == rb.updates
    assert all(len(r) >= 2 for r in ra.episode_returns)  # episodes ended on both sides


@pytest.mark.parametrize("envs_per_seed", [1, 2])
def test_resumed_trainer_is_the_uninterrupted_run(tmp_path: Path, envs_per_seed: int) -> None:
    straight = _trainer(envs_per_seed=envs_per_seed)
    straight.train(600)
    first = _trainer(envs_per_seed=envs_per_seed)
    first.train(250)  # past learning_starts, mid-episode
    path = tmp_path / "c.pt"
    checkpoint.save(first, path, {"run": 1}, {"done": 250})
    loaded = checkpoint.load(path, {"run": 1})
    assert loaded is not None
    resumed, meta = loaded
    assert meta == {"done": 250}
    resumed.train(350)
    _same_state(straight, resumed)


def test_a_checkpoint_never_continues_another_run(tmp_path: Path) -> None:
    path = tmp_path / "c.pt"
    assert checkpoint.load(path, {"run": 1}) is None  # no file
    checkpoint.save(_trainer(), path, {"run": 1})
    assert checkpoint.load(path, {"run": 2}) is None
    assert checkpoint.load(path, {"run": 1}) is not None
    path.write_bytes(b"not a checkpoint")
    assert checkpoint.load(path, {"run": 1}) is None
    checkpoint.remove(path)
    checkpoint.remove(path)  # gone already: no error
    assert not path.exists() and not list(tmp_path.iterdir())  # no temporary left behind


def test_envs_that_unpickle_fresh_are_refused(tmp_path: Path) -> None:
    spec = get_budget("quick").spec("ant")
    trainer = LockstepTrainer("sac", partial(ev.make_env, spec), [0],
                              spec.hyperparams.with_(hidden=(16, 16)), buffer_capacity=100)
    with pytest.raises(TypeError, match="AntEnv pickles as its constructor arguments"):
        checkpoint.save(trainer, tmp_path / "c.pt", {})
    assert not list(tmp_path.iterdir())


def test_a_checkpoint_of_a_dm_control_env_loads_headless(tmp_path: Path) -> None:
    """Unpickling a dm_control env imports dm_control by name, outside the env factory's
    headless import: load() must keep MUJOCO_GL=disable then, or dm_control loads GLFW (and
    tries a display) in the process that resumes."""
    spec = get_budget("quick").spec("cartpole")
    trainer = LockstepTrainer("sac", partial(ev.make_env, spec), [0],
                              spec.hyperparams.with_(hidden=(16, 16)), buffer_capacity=100)
    checkpoint.save(trainer, tmp_path / "c.pt", {"run": 1})
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = ("import os, sys\n"
            "from metapg_gp.train import checkpoint\n"
            f"assert checkpoint.load({str(tmp_path / 'c.pt')!r}, {{'run': 1}}) is not None\n"
            "print('dm_control' in sys.modules, 'glfw' in sys.modules, 'MUJOCO_GL' in os.environ)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False", "False"], out.stdout + out.stderr


def test_interrupted_evaluation_resumes_to_the_uninterrupted_record(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    plain = evaluate("sac", "pendulum", [0, 1], TINY)
    path = tmp_path / "c.pt"
    save = checkpoint.Checkpoint.save
    calls: list[int] = []

    def interrupted(self: checkpoint.Checkpoint, trainer: object, done: int, cpu_s: float) -> None:
        save(self, trainer, done, cpu_s)
        calls.append(done)
        if len(calls) == 5:
            raise KeyboardInterrupt  # a Ctrl-C or a kill after the 5th chunk

    monkeypatch.setattr(checkpoint.Checkpoint, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        evaluate("sac", "pendulum", [0, 1], TINY, checkpoint=str(path))
    assert path.is_file()
    monkeypatch.setattr(checkpoint.Checkpoint, "save", save)
    again = evaluate("sac", "pendulum", [0, 1], TINY, checkpoint=str(path))
    assert again.status == plain.status and again.scores == plain.scores
    assert again.per_seed == plain.per_seed
    assert again.extra["curves"] == plain.extra["curves"]
    assert again.extra["resumed_at_step"] == calls[-1] == 5 * 600 // ev.TRAIN_CHUNKS
    assert "resumed_at_step" not in plain.extra and not path.exists()
    other = evaluate("sac", "pendulum", [0, 2], TINY, checkpoint=str(path))
    assert "resumed_at_step" not in other.extra  # the file (gone) was not this run's anyway


def test_failed_training_removes_its_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "c.pt"
    short = tiny_budget("tiny-limit", cpu_s_per_seed_step=1e-12)
    rec = evaluate("sac", "pendulum", [0], short, checkpoint=str(path))
    assert rec.status is Status.TIMED_OUT and not path.exists()


PLUGIN = """
from metapg_gp.scoring.budgets import Budget, register_budget
register_budget(Budget(name="ckpt-repro", train_episodes={"pendulum": 6}, eval_episodes=1,
                       hyperparams={"hidden": (16, 16), "learning_starts": 200},
                       protocols={"pendulum": "train200-eval200"}))
"""


@pytest.mark.slow
def test_killed_reproduction_resumes_its_training_from_the_checkpoint(tmp_path: Path) -> None:
    (tmp_path / "ckpt_plugin.py").write_text(PLUGIN)
    env = {**os.environ, "METAPG_PLUGINS": "ckpt_plugin",
           "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}

    def cmd(run: str) -> list[str]:
        return [sys.executable, "-m", "metapg_gp.cli", "reproduce", "scores", "--env",
                "pendulum", "--seeds", "2", "--budget", "ckpt-repro", "--rows", "sac",
                "--backend", "serial", "--run-dir", str(tmp_path / run),
                "--out", str(tmp_path / f"{run}-out")]

    ckpts = tmp_path / "killed" / "checkpoints"
    kill_when(cmd("killed"), lambda: any(ckpts.glob("*.pt")), "a training checkpoint",
              env=env, settle=1.0)
    assert len(list(ckpts.glob("*.pt"))) == 1
    for run in ("killed", "straight"):
        res = subprocess.run(cmd(run), capture_output=True, text=True, env=env, timeout=600)
        assert res.returncode == 0, res.stderr
    assert not list(ckpts.glob("*.pt"))
    recs = []
    for run in ("killed", "straight"):
        with RunStore.open(tmp_path / run, readonly=True) as store:
            (key,) = [k for k, _ in store.db.execute("SELECT key, 1 FROM evaluations")]
            found = store.get_evaluation(key)
            assert found is not None
            recs.append(found.record)
    killed, straight = recs
    assert killed.extra["resumed_at_step"] > 0 and "resumed_at_step" not in straight.extra
    assert killed.per_seed == straight.per_seed and killed.scores == straight.scores
    assert killed.extra["curves"] == straight.extra["curves"]
