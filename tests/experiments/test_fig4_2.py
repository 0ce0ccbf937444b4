"""Figure 4.2 (issue 12 item 4): +experiment=fig4_2 trains and draws; the evaluate CLI's attention=
option draws it from a checkpoint; bad arguments and non-graph checkpoints fail clearly."""
from __future__ import annotations

import os

import pytest
import torch

# smoke budget, made smaller still: 25-step episodes, 4 worlds, 3 iterations of 1 PPO epoch
FAST = ["budget=smoke", "budget.num_envs=4", "budget.total_frames=320", "budget.eval_episodes=1", "env.episode_length=25",
        "algorithm.ppo_epochs=1", "threads=1"]
PNG = b"\x89PNG\r\n\x1a\n"


def _compose(overrides):
    from hydra import compose, initialize_config_dir

    from spacemarl.run import CONF_DIR
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """+experiment=fig4_2 at a tiny budget: trains AsyncCoMARL on async_satellite (n = 5), then draws."""
    from spacemarl.run import run
    out = tmp_path_factory.mktemp("fig4_2")
    summary = run(_compose(["+experiment=fig4_2", *FAST, f"run_dir={out}"]))
    assert summary["figure"] == str(out / "fig4_2.png")
    return out


def test_experiment_config():
    from omegaconf import OmegaConf

    from spacemarl.envs import AsyncEnvConfig
    cfg = OmegaConf.to_object(_compose(["+experiment=fig4_2", "budget=quick"]))
    assert isinstance(cfg.env, AsyncEnvConfig) and cfg.env.n_agents == 5
    assert (cfg.entry, cfg.experiment, cfg.algorithm.name, cfg.model.name, cfg.env.info_mode) == \
        ("fig4_2", "fig4_2", "asynccomarl", "graph", "graph")


def test_experiment_writes_figure(run_dir):
    assert (run_dir / "checkpoint.pt").exists()
    assert (run_dir / "fig4_2.png").read_bytes()[:8] == PNG


def test_experiment_writes_its_report_with_provenance(run_dir):
    import csv

    from spacemarl.report.run_report import read
    assert read(run_dir) == {"table": "fig4_2", "report": str(run_dir / "report.md")}
    md = (run_dir / "report.md").read_text()
    assert md.startswith("# Figure 4.2") and "commit `" in md and "cores" in md and "Wall time:" in md
    assert "success_rate" in md and (run_dir / "report.png").read_bytes()[:8] == PNG
    with open(run_dir / "report.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and {r["layer"] for r in rows} == {"1", "2"} and rows[0]["tau"] == "0"
    for tau in {r["tau"] for r in rows}:  # each layer's weights over the other nodes: 1 with a neighbour, else 0
        for layer in ("1", "2"):
            cell = [r for r in rows if r["tau"] == tau and r["layer"] == layer]
            total = sum(float(r["weight"]) for r in cell)
            has_edge = any(r["neighbour"] == "1" for r in cell)
            assert total == pytest.approx(1.0 if has_edge else 0.0, abs=2e-3), (tau, layer)
            assert all(float(r["weight"]) == 0 for r in cell if r["neighbour"] == "0")


def test_evaluate_cli_writes_figure_atomically(run_dir, tmp_path, capsys):
    from spacemarl.evaluate import main
    out = tmp_path / "figs" / "att.png"
    main([f"checkpoint={run_dir}", "episodes=1", f"attention={out}", "attention_agent=1"])
    assert out.read_bytes()[:8] == PNG
    assert os.listdir(out.parent) == ["att.png"]  # no temporary file left beside it
    assert f"attention: {out}" in capsys.readouterr().out


def test_recorded_decisions_and_weights(run_dir):
    from spacemarl.evaluate import checkpoint_env, load_policy
    from spacemarl.envs import build_env
    from spacemarl.report.fig4_2 import decision_times, record_episode
    env_cfg = checkpoint_env(str(run_dir))
    policy, _ = load_policy(str(run_dir), env_cfg)
    env = build_env(env_cfg, num_envs=1, seed=3)
    rec = record_episode(policy, env, agent=0)
    assert len(rec["steps"]) == 25
    dec = [s["t"] for s in rec["steps"] if s["decides"]]
    times = decision_times(rec)
    assert times[0] == dec[0] == 0 and times[-1] == dec[-1] and times[len(times) // 2] in dec
    for s in rec["steps"]:
        a, edges = s["attention"], s["edges"][0]  # [L, E], agent 0's in-edges
        assert a.shape[0] == 2 and float(a[:, ~edges].abs().max()) == 0.0
        torch.testing.assert_close(a.sum(-1), torch.full((2,), float(edges.any())), atol=1e-5, rtol=0)
        if not s["decides"]:  # an inactive agent sends nothing and hears no agent (masked graph)
            assert not bool(edges[:rec["n_agents"]].any())


@pytest.mark.parametrize("args,needles", [
    (["attention=fig.txt"], ["'fig.txt'", ".png", ".pdf", ".svg"]),
    (["attention=f.png", "attention_agent=7"], ["attention_agent=7", "0..4"]),
    (["attention_agent=1"], ["attention_agent=1", "attention=FIGURE.png"]),
    (["attention_agent=x"], ["attention_agent='x'", "int"]),
])
def test_bad_arguments(run_dir, args, needles, capsys):
    from spacemarl.evaluate import main
    with pytest.raises(SystemExit) as e:
        main([f"checkpoint={run_dir}", "episodes=1", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err
    for needle in needles:
        assert needle in err, (needle, err)


def test_non_graph_checkpoint(tmp_path, capsys):
    from spacemarl.evaluate import main
    from spacemarl.run import run
    run(_compose(["env=async_satellite", "env.n_agents=2", "+method=rmappo_local", *FAST, "budget.num_envs=2",
                  f"run_dir={tmp_path}"]))
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([f"checkpoint={tmp_path}", "episodes=1", f"attention={tmp_path / 'f.png'}"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "model=graph" in err and "MLPActor" in err and str(tmp_path) in err
    assert not (tmp_path / "f.png").exists()


def test_failed_write_keeps_the_old_figure(run_dir, tmp_path, monkeypatch):
    """The figure goes to a temporary file first: a writer that fails halfway leaves the old file whole."""
    import matplotlib.figure

    from spacemarl.evaluate import checkpoint_env, load_policy
    from spacemarl.report.fig4_2 import attention_figure
    env_cfg = checkpoint_env(str(run_dir))
    policy, _ = load_policy(str(run_dir), env_cfg)
    out = tmp_path / "att.png"
    out.write_bytes(b"old")

    def broken(self, fname, *args, **kwargs):
        with open(fname, "wb") as f:
            f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken)
    with pytest.raises(OSError, match="disk full"):
        attention_figure(policy, env_cfg, str(out), seed=0)
    assert out.read_bytes() == b"old" and os.listdir(tmp_path) == ["att.png"]
