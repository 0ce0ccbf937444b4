"""The crossing scenario of Table 3.5, the detailed evaluation (per agent / per class) and the
method / setup groups and seed resolver used by the table experiments."""
import pytest
import torch

from spacemarl.config import SETUPS, _seed_list
from spacemarl.envs import EnvConfig, make_env
from spacemarl.errors import ConfigError
from spacemarl.training.evaluation import evaluate, format_table
from spacemarl.training.extra_eval import evaluate_detailed, team_config
from spacemarl.training.policy import RandomPolicy


def test_crossing_paths_equal_and_cross_midway():
    env = make_env(n_agents=2, n_obstacles=0, num_envs=200, scenario="crossing", seed=7)
    env.reset()
    ps = env.physical_state()
    start, goal = ps["agent_pos"].double(), ps["goal_pos"].double()
    length = (goal - start).norm(dim=-1)
    assert torch.allclose(length[:, 0], length[:, 1], atol=1e-5)  # same distance to travel
    mid = 0.5 * (start + goal)
    assert torch.allclose(mid[:, 0], mid[:, 1], atol=1e-5)  # the straight paths cross at their midpoints
    d = start[:, 1] - start[:, 0]
    assert float(d.norm(dim=-1).min()) > 0.2  # no contact at reset
    assert float(start.abs().max()) <= 1.0 and float(goal.abs().max()) <= 1.0
    again = make_env(n_agents=2, n_obstacles=0, num_envs=200, scenario="crossing", seed=7)
    again.reset()
    assert torch.equal(again.physical_state()["agent_pos"], ps["agent_pos"])  # a fixed, seeded set


def test_crossing_needs_two_agents_rendezvous():
    with pytest.raises(ConfigError, match="scenario=crossing"):
        EnvConfig(n_agents=3, scenario="crossing").validate()
    with pytest.raises(ConfigError, match="env.scenario"):
        EnvConfig(scenario="nope").validate()
    make_env(n_agents=2, n_obstacles=3, num_envs=4, scenario="crossing").reset()  # obstacles placed too


def test_detailed_evaluation_matches_evaluate_and_splits_classes():
    cfg = EnvConfig(n_agents=3, n_obstacles=3, noise_sigma=[0.5])
    plain = evaluate(RandomPolicy({"agents": 5}, seed=1), cfg, 12, seed=5)
    detail, rows = evaluate_detailed(RandomPolicy({"agents": 5}, seed=1), cfg, 12, seed=5)
    assert len(rows["metrics"]["reward"]) == 12 and len(rows["agents"]["reached"][0]) == 3
    assert abs(sum(rows["metrics"]["reward"]) / 12 - plain["reward"]) < 1e-9  # the same episodes
    per_agent_dv = sum(a["actions"] for a in detail["per_agent"]) / 3 * (1.0 / 18.0 * 30.0)
    assert abs(per_agent_dv - plain["delta_v_per_agent_mps"]) < 1e-6
    assert abs(sum(a["actions"] for a in detail["per_agent"]) / 3 - plain["burns_per_agent"]) < 1e-9
    assert "burns_per_agent" in format_table(plain)  # the evaluation table prints it
    assert detail["per_class"]["noisy"]["count"] == 1 and detail["per_class"]["clean"]["count"] == 2
    assert set(detail["connectivity_pairs"]) == {"clean-clean", "clean-noisy"}
    clean = detail["per_class"]["clean"]["reward"]
    assert abs(clean - (detail["per_agent"][1]["reward"] + detail["per_agent"][2]["reward"]) / 2) < 1e-9
    assert team_config(EnvConfig(n_agents=3, noise_sigma=[0.1, 0.2, 0.3]), 2).noise_sigma == [0.1, 0.2]


def test_groups_and_seed_list():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from spacemarl.run import CONF_DIR
    expect = {"spacemarl": ("spacemarl", "graph", "graph", ""), "spacemarl_transfer": ("spacemarl", "graph", "graph",
              "ground"), "rmappo_global": ("rmappo", "mlp", "global", ""), "rmappo_local": ("rmappo", "mlp", "local", ""),
              "random": ("random", "graph", "graph", "")}
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for method, want in expect.items():
            c = OmegaConf.to_object(compose(config_name="config", overrides=[f"+method={method}"]))
            assert (c.algorithm.name, c.model.name, c.env.info_mode, c.pretrain_dynamics) == want, method
    assert (SETUPS["cluster"]["n_agents"], SETUPS["cluster"]["n_obstacles"]) == (4, 1)
    assert _seed_list(0, 2) == "0,1" and _seed_list(3, 2) == "0,1,2"
    with pytest.raises(ConfigError):
        _seed_list(0, 0)


@pytest.mark.parametrize("name,cells,extra", [("fig3_3", 7, []), ("fig3_3", 9, ["methods=all"]), ("table3_2", 2, []),
                                              ("table3_3", 8, []), ("table3_4", 9, []), ("table3_5", 2, []),
                                              ("table3_6", 10, []), ("table3_7", 6, []), ("tableA_3", 1, [])])
def test_experiment_sweeps_cover_the_table_layout(name, cells, extra):
    """Each experiment's multirun expands to cells x seeds jobs, and every printed cell of the
    table's layout is fed by one of them (the report's selectors match the sweep's values); a
    curves table (fig3_3) may hold methods its default sweep leaves out (QMIX, MATD3 without
    methods=all), which its report drops."""
    from hydra import compose, initialize_config_dir

    from spacemarl.report import matches
    from spacemarl.report.callback import sweep_jobs
    from spacemarl.report.collect import Job
    from spacemarl.report.tables import TABLES
    from spacemarl.run import CONF_DIR
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"+experiment={name}", "budget=thesis", *extra],
                      return_hydra_config=True)
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN" and "joblib" in cfg.hydra.launcher._target_
    assert cfg.threads == 1 and cfg.hydra.callbacks.report._target_.endswith("ReportCallback")
    jobs = [Job(overrides=o) for o in sweep_jobs(cfg)]
    assert len(jobs) == cells * 5  # budget=thesis: 5 seeds
    fed = 0
    for e in TABLES[name].entries:
        for sel in e.cells.values():
            n = sum(matches(j, sel) for j in jobs)
            if n == 0 and TABLES[name].figure == "curves":
                continue
            fed += 1
            assert n == (5 if sel or cells == 1 else len(jobs)), (e.row, e.column)
    assert fed >= cells
