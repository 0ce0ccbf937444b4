"""Rover-Tower's configuration round trip and CLI, and its one-group layout with the pair graph
(the form AsyncCoMARL and the other single-network learners train on)."""
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from spacemarl.envs import RoverTowerConfig
from spacemarl.errors import ConfigError

from .rover_tower_scenes import EM, FAR, MSG, N, PERM, make, scene, step, step_single


def test_a_saved_env_config_comes_back_as_its_own_family():
    """Checkpoints store asdict(env config); evaluation rebuilds the family it was trained in."""
    from dataclasses import asdict

    from spacemarl.envs import AsyncEnvConfig, EnvConfig
    from spacemarl.envs.registry import config_from_dict
    for cfg in (EnvConfig(n_agents=4), AsyncEnvConfig(mu_max=3), RoverTowerConfig(mode="async")):
        back = config_from_dict(asdict(cfg))
        assert type(back) is type(cfg) and back == cfg
    old = {k: v for k, v in asdict(EnvConfig()).items() if k != "fuel_per_burn"}  # saved before a field existed
    assert type(config_from_dict(old)) is EnvConfig


# ---------------------------------------------------------------- one group and the pair graph
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_one_group_is_the_two_classes_in_one_block_layout(mode):
    """Same seed, same actions: the single group's rows are [class one-hot, rover block, tower block] of the
    class groups' observations, its rewards and masks are theirs, and the worlds stay identical."""
    classes = make(num_envs=3, seed=4, mode=mode, episode_length=8)
    single = make(num_envs=3, seed=4, mode=mode, episode_length=8, groups="single")
    assert single.group_map == {"agents": classes.group_map["rovers"] + classes.group_map["towers"]}
    rd, td_ = N + MSG + 4, N + 4
    tc, ts = classes.reset(), single.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(8):
        obs = ts["agents", "observation"]
        assert obs.shape == (3, 2 * N, 2 + rd + td_)
        assert torch.equal(obs[:, :N, :2], torch.tensor([1.0, 0.0]).expand(3, N, 2))
        assert torch.equal(obs[:, N:, :2], torch.tensor([0.0, 1.0]).expand(3, N, 2))
        assert torch.equal(obs[:, :N, 2:2 + rd], tc["rovers", "observation"])
        assert torch.equal(obs[:, N:, 2 + rd:], tc["towers", "observation"])
        assert not obs[:, :N, 2 + rd:].any() and not obs[:, N:, 2:2 + rd].any()
        for key in ("active", "valid"):
            assert torch.equal(ts["agents", key], torch.cat([tc["rovers", key], tc["towers", key]], 1))
        r, t = torch.randint(0, 5, (3, N), generator=g), torch.randint(0, 5, (3, N), generator=g)
        tc, ts = step(classes, r, t), step_single(single, r, t)
        assert torch.equal(ts["agents", "reward"], torch.cat([tc["rovers", "reward"], tc["towers", "reward"]], 1))
    assert torch.equal(ts["episode_metrics"], tc["episode_metrics"])


def test_pair_graph_has_one_edge_from_the_partner_when_both_act():
    env = make(num_envs=1, mode="async", groups="single", info_mode="graph", episode_length=6)
    check_env_specs(env)
    env.reset()
    # rovers then towers: rover PERM[0] = 2 acts every 2 steps, tower 0 every 3: edges at t = 0 and 6 only
    mu = torch.tensor([[1, 1, 2, 1, 3, 1, 1, 1]])
    td = scene(env, landmarks=FAR, mu=mu, next_due=torch.zeros(1, 2 * N, dtype=torch.long))
    tower0, rover2 = N + 0, 2
    for t in range(6):
        a = td["agents"]
        mask = a["edge_mask"][0]
        # every edge joins two partners that both act at t
        partners = torch.zeros(2 * N, 2 * N, dtype=torch.bool)
        for i, r in enumerate(PERM):
            partners[r, N + i] = partners[N + i, r] = True
        act = a["active"][0]
        assert torch.equal(mask, partners & act.unsqueeze(-1) & act.unsqueeze(-2))
        assert bool(mask[rover2, tower0]) == bool(mask[tower0, rover2]) == (t == 0)
        # the node features of every view are every agent's observation; no geometry, one node type
        assert torch.equal(a["node_features"][0], a["observation"][0].expand(2 * N, 2 * N, -1))
        assert not a["edge_dist"].any() and not a["node_type"].any()
        td = step_single(env, towers=1)
    # the graph's edges are the channels f_comm counts: 3 pairs x 6 steps + pair 0 once, of 24
    assert torch.allclose(td["episode_metrics"][0, EM["comm_frequency"]], torch.tensor(19 / 24))


def test_graph_needs_the_single_group():
    with pytest.raises(ConfigError, match="env.groups='single'"):
        RoverTowerConfig(info_mode="graph").validate()
    with pytest.raises(ConfigError, match="classes, single"):
        RoverTowerConfig(groups="pairs").validate()


def test_the_cli_drops_the_satellite_task_for_taskless_families():
    from dataclasses import fields

    from hydra.core.config_store import ConfigStore

    from spacemarl.config import TASKLESS_ENVS, register_configs
    from spacemarl.run import without_task_for_taskless_env
    register_configs()
    options = ConfigStore.instance().repo["env"]
    taskless = {name.removesuffix(".yaml") for name, node in options.items()
                if "task" not in {f.name for f in fields(type(node.node._metadata.object_type()))}}
    assert taskless == set(TASKLESS_ENVS)
    assert without_task_for_taskless_env(["env=rover_tower", "seed=1"]) == ["env=rover_tower", "~task", "seed=1"]
    assert without_task_for_taskless_env(["-m", "env=rover_tower", "--cfg", "job"])[:3] == ["-m", "env=rover_tower", "~task"]
    assert without_task_for_taskless_env(["env=rover_tower", "~task"]) == ["env=rover_tower", "~task"]
    assert without_task_for_taskless_env(["env=cw"]) == ["env=cw"]
