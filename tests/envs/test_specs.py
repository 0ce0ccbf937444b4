import itertools

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from spacemarl.envs import make_env
from spacemarl.envs.config import DYNAMICS, INFO_MODES
from spacemarl.envs.tasks import get_task, task_names


@pytest.mark.parametrize("dynamics,task,info_mode", [
    (d, t, i) for d, t, i in itertools.product(DYNAMICS, task_names(), INFO_MODES)
    if get_task(t).dynamics is None or d in get_task(t).dynamics])
def test_check_env_specs(dynamics, task, info_mode):
    env = make_env(dynamics, task, n_agents=3, n_obstacles=2, num_envs=4, info_mode=info_mode, seed=1)
    check_env_specs(env, seed=1)


def test_shapes_and_dtype64():
    env = make_env("cw", "rendezvous", n_agents=4, n_obstacles=2, num_envs=5, dtype=torch.float64)
    td = env.reset()
    e = 4 + 4 + 2
    assert td["agents", "observation"].shape == (5, 4, 6)
    assert td["agents", "node_features"].shape == (5, 4, e, 6)
    assert td["agents", "node_features"].dtype == torch.float64
    assert td["agents", "edge_mask"].shape == (5, 4, e)
    ps = env.physical_state()
    assert ps["agent_pos"].shape == (5, 4, 2) and ps["obstacle_pos"].shape == (5, 2, 2)


def test_one_agent_no_obstacles_and_global_dim():
    env = make_env("ground", "rendezvous", n_agents=1, n_obstacles=0, num_envs=3, info_mode="global")
    td = env.rollout(30, break_when_any_done=False)
    assert td["agents", "observation"].shape[-1] == 6 + 2 * (2 - 1)
    env = make_env("cw", "trailing", n_agents=5, n_obstacles=3, num_envs=2, info_mode="global")
    assert env.reset()["agents", "observation"].shape[-1] == 6 + 2 * (5 + 2 + 3 - 1)
