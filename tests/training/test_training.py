"""Learner: smoke runs, a tiny problem that must be learned, resume, transfer, bad input."""
import csv
import math
import time
from dataclasses import replace

import pytest
import torch

from spacemarl.algorithms.mappo import MAPPOConfig
from spacemarl.algorithms.random import RandomConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import EnvConfig
from spacemarl.errors import ConfigError
from spacemarl.training.checkpoint import load_checkpoint, save_checkpoint
from spacemarl.training.train import train


def make_cfg(tmp_path, algorithm="spacemarl", model="graph", info_mode="graph", epochs=2, **budget):
    """A small, fast run: smoke budget, 16 worlds, 2 PPO epochs unless asked otherwise."""
    b = replace(BUDGETS["smoke"], **{"num_envs": 16, "total_frames": 2 * 16 * 50, "eval_episodes": 8, **budget})
    return validate(RunConfig(env=EnvConfig(info_mode=info_mode),
                              algorithm=RandomConfig() if algorithm == "random" else
                              MAPPOConfig(name=algorithm, ppo_epochs=epochs),
                              model=ModelConfig(name=model), budget=b, run_dir=str(tmp_path),
                              logger=LoggerConfig(backends=["csv"], progress_bar=False)))


@pytest.mark.parametrize("algorithm,model,info_mode", [("spacemarl", "graph", "graph"), ("rmappo", "mlp", "local"),
                                                      ("rmappo", "mlp", "global"), ("random", "graph", "graph")])
def test_smoke_each_algorithm(tmp_path, algorithm, model, info_mode):
    summary = train(make_cfg(tmp_path, algorithm, model, info_mode))
    ev = summary["final_eval"]
    for k in ("success_rate", "collision_episode_rate", "connectivity", "comm_frequency"):
        assert 0.0 <= ev[k] <= 1.0
    assert ev["episodes"] == 8
    assert (tmp_path / "summary.json").exists()
    if algorithm != "random":
        assert (tmp_path / "checkpoint.pt").exists() and (tmp_path / "metrics.csv").exists()


def assert_same_state(a, b, path=""):
    """Nested dicts of tensors (state dicts, optimiser states, tensordicts) are bit-identical."""
    from tensordict import TensorDictBase
    if isinstance(a, TensorDictBase) and isinstance(b, TensorDictBase):
        a, b = a.to_dict(), b.to_dict()
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_same_state(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{path}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    else:
        assert a == b, path


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("time_s", "fps")} for r in csv.DictReader(f)]


@pytest.mark.parametrize("algorithm,model,info_mode", [("rmappo", "mlp", "local"), ("spacemarl", "graph", "graph")])
def test_resume_continues_exactly(tmp_path, algorithm, model, info_mode):
    """Parameters, optimiser, normaliser and generators bit-identical, and identical log rows, after resume."""
    full = make_cfg(tmp_path / "full", algorithm, model, info_mode, epochs=1, total_frames=4 * 16 * 50,
                    eval_every=2, checkpoint_every=2)
    train(full)
    part = replace(full, run_dir=str(tmp_path / "part"), budget=replace(full.budget, total_frames=2 * 16 * 50))
    train(part)
    resumed = replace(part, resume=True, budget=full.budget)
    train(resumed)
    a, b = load_checkpoint(tmp_path / "full"), load_checkpoint(tmp_path / "part")
    assert a["counters"]["iteration"] == b["counters"]["iteration"] == 4
    assert_same_state(a["algorithm"], b["algorithm"])
    assert _rows(tmp_path / "full" / "metrics.csv") == _rows(tmp_path / "part" / "metrics.csv")


def test_resume_with_other_settings_is_an_error_naming_them(tmp_path):
    """The restored optimiser would keep the old learning rate (and other settings the old schedule): a resume whose
    run-defining settings differ from the checkpoint's is refused, naming each one; where it runs may change."""
    from spacemarl.training.experiment import Experiment
    part = make_cfg(tmp_path, "rmappo", "mlp", "local", epochs=1, total_frames=16 * 50)
    train(part)
    other = replace(part, resume=True, seed=3, algorithm=replace(part.algorithm, lr=part.algorithm.lr / 10))
    with pytest.raises(ConfigError, match=rf"algorithm.lr={part.algorithm.lr!r} there, {part.algorithm.lr / 10!r} "
                                          r"now; seed=0 there, 3 now\)"):
        Experiment(other)
    same = replace(part, resume=True, threads=1, seeds=3, budget=replace(part.budget, total_frames=2 * 16 * 50))
    assert Experiment(same).iteration == 1


def test_a_resumed_transfer_runs_wall_time_counts_the_earlier_pretraining(tmp_path):
    """The pre-training finished in an earlier sitting (its checkpoint says it ran 1e6 s): the resumed cell's
    wall time includes it."""
    cfg = make_cfg(tmp_path, "rmappo", "mlp", "local", epochs=1, total_frames=16 * 50, transfer_frames=16 * 50)
    cfg = replace(cfg, pretrain_dynamics="ground")
    assert train(cfg)["wall_time_s"] < 1e5
    ck = load_checkpoint(tmp_path / "pretrain")
    ck["counters"]["wall_s"] += 1e6
    save_checkpoint(tmp_path / "pretrain" / "checkpoint.pt", ck)
    assert train(replace(cfg, resume=True))["wall_time_s"] >= 1e6


def test_a_checkpoints_wall_time_counts_evaluations_and_an_older_one_its_loop_time(tmp_path, monkeypatch):
    """The wall time a checkpoint carries to the next sitting is the process's, evaluations included (each made
    0.3 s slower here), not only the training iterations' (``elapsed``); a checkpoint written before that
    counter existed resumes with its loop time."""
    import spacemarl.training.experiment as experiment
    real_evaluate = experiment.Experiment.evaluate

    def slow_evaluate(self):
        time.sleep(0.3)
        return real_evaluate(self)

    monkeypatch.setattr(experiment.Experiment, "evaluate", slow_evaluate)
    cfg = make_cfg(tmp_path, "rmappo", "mlp", "local", epochs=1, total_frames=2 * 16 * 50, eval_every=1)
    train(cfg)
    c = load_checkpoint(tmp_path)["counters"]
    assert c["wall_s"] >= c["elapsed"] + 2 * 0.3  # two evaluations before the final checkpoint
    old = load_checkpoint(tmp_path)
    del old["counters"]["wall_s"]
    old["counters"]["elapsed"] += 1e6
    save_checkpoint(tmp_path / "checkpoint.pt", old)
    assert experiment.Experiment(replace(cfg, resume=True)).restored_wall == c["elapsed"] + 1e6


def test_wall_time_checkpoints_let_a_crashed_run_resume_exactly(tmp_path, monkeypatch):
    """budget.checkpoint_minutes saves between the checkpoint_every iterations (0: only those and the end);
    a run that dies after such a checkpoint resumes to the uninterrupted run's state and log rows."""
    import spacemarl.training.experiment as experiment

    class Crash(Exception):
        pass

    saved, real_save = [], experiment.save_checkpoint

    def recording(path, payload, crash_at=None):
        if payload["counters"]["iteration"] == crash_at:
            raise Crash
        saved.append(payload["counters"]["iteration"])
        return real_save(path, payload)

    monkeypatch.setattr(experiment, "save_checkpoint", recording)
    full = make_cfg(tmp_path / "full", "rmappo", "mlp", "local", epochs=1, total_frames=3 * 16 * 50,
                    eval_every=1000, checkpoint_every=1000, checkpoint_minutes=0.0)
    train(full)
    assert saved == [3]
    saved.clear()
    part = replace(full, run_dir=str(tmp_path / "part"), budget=replace(full.budget, checkpoint_minutes=1e-9))
    monkeypatch.setattr(experiment, "save_checkpoint", lambda p, d: recording(p, d, crash_at=2))
    with pytest.raises(Crash):
        train(part)
    assert saved == [1]  # iteration 1 by wall time; the process died at iteration 2's save
    ck = load_checkpoint(tmp_path / "part")  # the crashed sitting: pretend it ran 1e6 s
    ck["counters"]["wall_s"] += 1e6
    real_save(tmp_path / "part" / "checkpoint.pt", ck)
    monkeypatch.setattr(experiment, "save_checkpoint", recording)
    summary = train(replace(part, resume=True))
    assert saved == [1, 2, 3]
    assert summary["wall_time_s"] >= 1e6  # a resumed run's wall time counts the sittings before it
    a, b = load_checkpoint(tmp_path / "full"), load_checkpoint(tmp_path / "part")
    assert_same_state(a["algorithm"], b["algorithm"])
    assert _rows(tmp_path / "full" / "metrics.csv") == _rows(tmp_path / "part" / "metrics.csv")
    for key, bad in (("checkpoint_minutes", -1.0), ("checkpoint_every", 0)):
        with pytest.raises(ConfigError, match=f"budget.{key}={bad}"):
            validate(replace(full, budget=replace(full.budget, **{key: bad})))


def test_same_seed_same_result(tmp_path):
    c1 = make_cfg(tmp_path / "a", "rmappo", "mlp", "local")
    c2 = replace(c1, run_dir=str(tmp_path / "b"))
    s1, s2 = train(c1), train(c2)
    assert s1["final_eval"] == s2["final_eval"]


@pytest.mark.parametrize("algorithm,model,info_mode", [("rmappo", "mlp", "local"), ("spacemarl", "graph", "graph")])
def test_init_from_starts_from_the_saved_weights_and_value_normaliser(tmp_path, algorithm, model, info_mode):
    """Before its first update, a run with init_from holds exactly the saved actor, critic and
    value-normaliser state (transfer learning's critic predicts in the normaliser's units)."""
    from spacemarl.training.experiment import Experiment
    src = make_cfg(tmp_path / "a", algorithm, model, info_mode, epochs=1)
    train(src)
    saved = load_checkpoint(tmp_path / "a")["algorithm"]
    assert float(saved["normalizer"]["agents"]["debias"]) > 0 and float(saved["normalizer"]["agents"]["mean"]) != 0
    fresh = Experiment(replace(src, run_dir=str(tmp_path / "fresh"), seed=1)).algorithm
    started = Experiment(replace(src, run_dir=str(tmp_path / "c"), seed=1, init_from=str(tmp_path / "a"))).algorithm
    now = started.state_dict()
    for name in ("actor", "critic", "normalizer"):
        assert_same_state(now[name], saved[name], name)
    assert not torch.equal(fresh.normalizers["agents"].mean, started.normalizers["agents"].mean)


def test_rollout_is_whole_episodes_as_configured(tmp_path):
    """episodes_per_iteration means what it says for every episode length (25 and 30 steps)."""
    from spacemarl.training.experiment import Experiment
    for task, steps in (("rendezvous", 25), ("cluster", 30)):
        cfg = make_cfg(tmp_path / task, "rmappo", "mlp", "local")
        cfg = validate(replace(cfg, env=replace(cfg.env, task=task),
                               algorithm=replace(cfg.algorithm, episodes_per_iteration=2)))
        assert Experiment(cfg).frames_per_iter == cfg.budget.num_envs * 2 * steps
    with pytest.raises(ConfigError, match="chunk_length=7 must divide"):
        validate(replace(cfg, algorithm=replace(cfg.algorithm, chunk_length=7)))


def test_num_envs_and_eval_seed_are_defined_once():
    """The training batch is budget.num_envs only: env has no num_envs setting to ignore, and
    the evaluation seed default lives in RunConfig only."""
    import pathlib

    from hydra import compose, initialize_config_dir
    from hydra.errors import ConfigCompositionException

    import spacemarl
    from spacemarl.run import CONF_DIR
    assert "num_envs" not in {f.name for f in __import__("dataclasses").fields(EnvConfig)}
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        assert compose(config_name="config", overrides=["budget.num_envs=8"]).budget.num_envs == 8
        with pytest.raises(ConfigCompositionException):
            compose(config_name="config", overrides=["env.num_envs=8"])
    pkg = pathlib.Path(spacemarl.__file__).parent
    hits = [p for p in pkg.rglob("*.py") if str(RunConfig.eval_seed) in p.read_text()]
    assert [p.name for p in hits] == ["config.py"]


def test_bad_checkpoints_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        train(replace(make_cfg(tmp_path / "x", "rmappo", "mlp", "local"), init_from=str(tmp_path / "nope.pt")))
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(ConfigError, match="could not be read|not a spacemarl checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    src = make_cfg(tmp_path / "g3", "rmappo", "mlp", "global")
    train(src)
    bigger = replace(src, run_dir=str(tmp_path / "g5"), env=replace(src.env, n_agents=5),
                     init_from=str(tmp_path / "g3" / "checkpoint.pt"))
    with pytest.raises(ConfigError, match="do not fit"):
        train(bigger)


def test_checkpoint_write_is_atomic(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"algorithm": {"w": torch.ones(2)}})

    class Boom:
        def __reduce__(self):
            raise RuntimeError("disk full")
    with pytest.raises(Exception):
        save_checkpoint(path, {"algorithm": {"w": torch.zeros(2)}, "bad": Boom()})
    assert torch.equal(load_checkpoint(path)["algorithm"]["w"], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_nan_loss_is_a_clear_error(tmp_path):
    from spacemarl.training.ppo_update import TrainingError
    cfg = make_cfg(tmp_path, "rmappo", "mlp", "local")
    cfg = replace(cfg, env=replace(cfg.env, goal_bonus=math.inf, goal_radius_km=5.0))
    with pytest.raises(TrainingError, match="non-finite"):
        train(cfg)


def test_tiny_problem_is_learned(tmp_path):
    """One agent, ground dynamics, no obstacles, 150 m goal radius: a working gradient gets there.

    Measured: 0.95 success after these 40k steps (random policy: below 0.3).
    """
    cfg = make_cfg(tmp_path, "rmappo", "mlp", "local", epochs=4, total_frames=32 * 50 * 25, num_envs=32,
                   eval_every=1000, checkpoint_every=1000, eval_episodes=100)
    cfg = replace(cfg, env=replace(cfg.env, dynamics="ground", n_agents=1, n_obstacles=0, goal_radius_km=0.15))
    ev = train(cfg)["final_eval"]
    rnd = train(replace(cfg, algorithm=RandomConfig(), run_dir=str(tmp_path / "r")))
    assert rnd["final_eval"]["success_rate"] < 0.3
    assert ev["success_rate"] >= 0.8, ev


def test_evaluate_cli_other_team_size_and_render(tmp_path, capsys):
    from PIL import Image

    from spacemarl.evaluate import main as evaluate_main
    train(make_cfg(tmp_path / "run"))
    gif = tmp_path / "episode.gif"
    summary = evaluate_main([f"checkpoint={tmp_path / 'run'}", "n_agents=5", "episodes=6", f"render={gif}"])
    assert summary["episodes"] == 6 and 0.0 <= summary["success_rate"] <= 1.0
    assert "N=5" in capsys.readouterr().out
    assert Image.open(gif).n_frames == 26
    with pytest.raises(SystemExit) as e:
        evaluate_main([f"checkpoint={tmp_path / 'missing'}"])
    assert e.value.code == 2


def test_evaluation_does_not_disturb_training(tmp_path):
    often = make_cfg(tmp_path / "often", "rmappo", "mlp", "local", total_frames=3 * 16 * 50, eval_every=1)
    never = replace(often, run_dir=str(tmp_path / "never"), budget=replace(often.budget, eval_every=1000))
    train(often)
    train(never)
    a, b = load_checkpoint(tmp_path / "often"), load_checkpoint(tmp_path / "never")
    assert_same_state(a["algorithm"]["actor"], b["algorithm"]["actor"])


def test_all_loggers_offline(tmp_path):
    cfg = make_cfg(tmp_path, "rmappo", "mlp", "local", epochs=1)
    cfg = replace(cfg, logger=replace(cfg.logger, backends=["csv", "tensorboard", "wandb"], wandb_mode="offline"))
    train(cfg)
    assert len(_rows(tmp_path / "metrics.csv")) == 2
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    run_id = (tmp_path / "wandb_id.txt").read_text().strip()
    assert list((tmp_path / "wandb").glob(f"offline-run-*-{run_id}"))
