"""Exports of the satellite env: PettingZoo ParallelEnv (one world) and a Gymnasium single-agent id."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from spacemarl.envs import EnvConfig, SatelliteEnv
from spacemarl.errors import ConfigError

pettingzoo = pytest.importorskip("pettingzoo")


def _native_rollout(cfg: EnvConfig, seed: int, actions: list[list[int]]):
    env = SatelliteEnv(cfg, num_envs=1, seed=seed)
    td = env.reset()
    obs, rew = [td["agents", "observation"][0].clone()], []
    for a in actions:
        td = env.step(TensorDict({"agents": TensorDict({"action": torch.tensor([a])}, batch_size=[1, cfg.n_agents])},
                                 batch_size=[1]))["next"]
        obs.append(td["agents", "observation"][0].clone())
        rew.append(td["agents", "reward"][0, :, 0].clone())
    return torch.stack(obs), torch.stack(rew)


@pytest.mark.parametrize("info_mode", ["local", "graph"])
def test_parallel_api_test(info_mode):
    from pettingzoo.test import parallel_api_test

    from spacemarl.envs.pettingzoo_env import parallel_env
    env = parallel_env(info_mode=info_mode, n_agents=3, n_obstacles=2)
    parallel_api_test(env, num_cycles=env.env.steps_per_episode + 3)
    obs, infos = env.reset(seed=4)
    assert env.agents == ["agent_0", "agent_1", "agent_2"] and all(env.observation_space(a).contains(obs[a])
                                                                     for a in env.agents)
    steps = 0
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: 0 for a in env.agents})
        steps += 1
    assert steps == env.env.steps_per_episode and all(truncs.values()) and not any(terms.values())
    assert set(infos["agent_0"]["episode_metrics"]) == set(env.env.metric_names)


def test_pettingzoo_matches_the_native_env_and_checks_actions():
    from spacemarl.envs.pettingzoo_env import parallel_env
    cfg = EnvConfig.from_kwargs(info_mode="local", n_agents=3, n_obstacles=1)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, size=(cfg.steps_per_episode, 3)).tolist()
    obs_ref, rew_ref = _native_rollout(cfg, 7, actions)
    env = parallel_env(cfg, seed=7)
    obs, _ = env.reset()
    got_obs, got_rew = [np.stack([obs[a] for a in env.possible_agents])], []
    for a in actions:
        obs, rew, *_ = env.step(dict(zip(env.possible_agents, a)))
        got_obs.append(np.stack([obs[x] for x in env.possible_agents]))
        got_rew.append([rew[x] for x in env.possible_agents])
    np.testing.assert_array_equal(np.stack(got_obs), obs_ref.numpy())
    np.testing.assert_allclose(np.array(got_rew), rew_ref.numpy(), rtol=1e-6)
    env.reset(seed=1)
    with pytest.raises(ValueError, match=r"out of range; valid: 0..4"):
        env.step({a: 9 for a in env.agents})
    with pytest.raises(ValueError, match=r"missing \['agent_2'\]"):
        env.step({"agent_0": 0, "agent_1": 0})
    with pytest.raises(ConfigError, match="unknown env setting"):
        parallel_env(n_agent=3)


@pytest.mark.parametrize("info_mode", ["local", "graph"])
def test_torchrl_pettingzoo_wrapper_round_trip(info_mode):
    """Ours -> PettingZoo -> TorchRL's PettingZooWrapper: valid specs, and the native env's numbers."""
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    from spacemarl.envs.pettingzoo_env import parallel_env
    cfg = EnvConfig.from_kwargs(info_mode=info_mode, n_agents=3, n_obstacles=2)
    with pytest.warns(UserWarning, match="PettingZoo in TorchRL is tested"):  # TorchRL's version note
        wrapped = PettingZooWrapper(parallel_env(cfg, seed=3), use_mask=False)
    assert wrapped.group_map == {"agent": ["agent_0", "agent_1", "agent_2"]}
    check_env_specs(wrapped, seed=3)
    actions = [[i % 5, (i + 1) % 5, (2 * i) % 5] for i in range(cfg.steps_per_episode)]
    obs_ref, rew_ref = _native_rollout(cfg, 11, actions)
    wrapped = PettingZooWrapper(parallel_env(cfg), use_mask=False)
    td = wrapped.reset(seed=11)  # passed on to our reset(seed=11): the native env's first episode
    key = ("agent", "observation") + (("observation",) if info_mode == "graph" else ())  # a Dict space nests
    obs, rew = [td[key].clone()], []
    for a in actions:
        td["agent", "action"] = torch.tensor(a)
        out = wrapped.step(td)["next"]
        obs.append(out[key].clone())
        rew.append(out["agent", "reward"][:, 0].clone())
        td = out
    assert bool(out["done"].all())
    torch.testing.assert_close(torch.stack(obs), obs_ref)
    torch.testing.assert_close(torch.stack(rew), rew_ref)
    if info_mode == "graph":
        assert td["agent", "observation", "node_features"].shape == (3, cfg.n_entities, 6)
        mask = td["agent", "observation", "edge_mask"]  # MultiBinary: int8 0/1 in TorchRL
        assert mask.dtype == torch.int8 and set(mask.unique().tolist()) <= {0, 1}


def test_gymnasium_single_agent():
    import gymnasium as gym
    from torchrl.envs.utils import check_env_specs

    from spacemarl.envs.gym_env import GYM_IDS, SingleAgentSatelliteEnv
    check_env_specs(SingleAgentSatelliteEnv(n_obstacles=2, info_mode="graph"))
    assert set(GYM_IDS) <= set(gym.registry)
    env = gym.make("spacemarl/Satellite-v0", dynamics="cw_j2", to_numpy=True)
    assert env.action_space == gym.spaces.Discrete(5) and env.observation_space["observation"].shape == (6,)
    o1, info = env.reset(seed=5)
    o2, _ = env.reset(seed=5)
    np.testing.assert_array_equal(o1["observation"], o2["observation"])
    assert env.observation_space.contains(o1) and "episode_metrics" in info
    steps, done = 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        done = bool(terminated) or bool(truncated)
        steps += 1
    assert steps == SingleAgentSatelliteEnv().steps_per_episode and bool(truncated) and not bool(terminated)
    assert float(info["episode_metrics"][0]) >= 0 and np.shape(reward) == (1,)
    # module:id form imports the registering module itself
    env = gym.make("spacemarl.envs.gym_env:spacemarl/SatelliteObstacles-v0")
    assert env.unwrapped._env.cfg.n_obstacles == 3 if hasattr(env.unwrapped, "_env") else True
    with pytest.raises(ConfigError, match="valid: n_agents=1"):
        SingleAgentSatelliteEnv(n_agents=2)
