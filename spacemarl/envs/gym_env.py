"""Gymnasium export for single-agent use: one satellite in one world, registered with ``EnvBase.register_gym``.

    import gymnasium as gym
    import spacemarl.envs.gym_env  # registers the ids below (or: gym.make("spacemarl.envs.gym_env:spacemarl/Satellite-v0"))
    env = gym.make("spacemarl/Satellite-v0", dynamics="cw_j2", n_obstacles=3)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

:class:`SingleAgentSatelliteEnv` is a TorchRL env with batch size ``[]`` over a
:class:`~spacemarl.envs.SatelliteEnv` with ``num_envs=1`` and ``n_agents=1``: ``observation``
[obs_dim] (``info_mode=local`` by default; ``global`` too; ``graph`` adds ``node_features``,
``node_type``, ``edge_mask``, ``edge_dist``), ``action`` ``Discrete(5)``, ``reward`` [1]; an episode
is truncated after ``steps_per_episode`` steps. ``episode_metrics`` (``spacemarl.envs.METRIC_NAMES``,
non-zero on the last step) goes to gym's ``info``.

Registered ids (any :class:`~spacemarl.envs.EnvConfig` field is a ``gym.make`` keyword):

* ``spacemarl/Satellite-v0``: Clohessy-Wiltshire rendezvous, no obstacles by default;
* ``spacemarl/SatelliteObstacles-v0``: the same with 3 obstacles.

``gym.make`` returns tensors; ``to_numpy=True`` gives numpy arrays.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from spacemarl.envs.config import EnvConfig
from spacemarl.envs.satellite_env import SatelliteEnv
from spacemarl.errors import ConfigError

GYM_IDS: dict[str, dict[str, Any]] = {
    "spacemarl/Satellite-v0": {"n_obstacles": 0},
    "spacemarl/SatelliteObstacles-v0": {"n_obstacles": 3},
}


class SingleAgentSatelliteEnv(EnvBase):
    """One satellite (``n_agents=1``) in one world, with flat TorchRL keys (batch size ``[]``)."""

    def __init__(self, cfg: EnvConfig | None = None, seed: int = 0, device: str | torch.device = "cpu",
                 dtype: torch.dtype = torch.float32, **overrides: Any):
        if cfg is None:
            overrides.setdefault("info_mode", "local")
            cfg = EnvConfig.from_kwargs(**{"n_agents": 1, **overrides})
        elif overrides:
            raise ConfigError(f"give either cfg or EnvConfig fields, not both (got cfg and {sorted(overrides)})")
        if cfg.n_agents != 1:
            raise ConfigError(f"n_agents={cfg.n_agents}: the single-agent env has one satellite; valid: n_agents=1 "
                              "(for teams use spacemarl.envs.SatelliteEnv or the PettingZoo adapter)")
        super().__init__(batch_size=torch.Size([]), device=torch.device(device))
        self.cfg = cfg.validate()
        self.inner = SatelliteEnv(self.cfg, num_envs=1, seed=seed, dtype=dtype, device=device)
        self.metric_names = self.inner.metric_names
        self.steps_per_episode = self.inner.steps_per_episode
        agents = self.inner.observation_spec["agents"]
        self._obs_keys = list(agents.keys())
        dev = self.device
        self.observation_spec = Composite(
            {k: agents[k][0, 0].clone() for k in self._obs_keys},
            episode_metrics=Unbounded((len(self.metric_names),), dtype=dtype, device=dev), shape=(), device=dev)
        self.action_spec = Categorical(5, shape=(), dtype=torch.long, device=dev)
        self.reward_spec = Unbounded((1,), dtype=dtype, device=dev)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool, device=dev), shape=(), device=dev)

    def _flat(self, out: TensorDictBase, with_reward: bool) -> TensorDictBase:
        agents = out.get("agents")
        td = {k: agents.get(k)[0, 0] for k in self._obs_keys}
        td["episode_metrics"] = out.get("episode_metrics")[0]
        for k in ("done", "terminated", "truncated"):
            td[k] = out.get(k)[0]
        if with_reward:
            td["reward"] = agents.get("reward")[0, 0]
        return TensorDict(td, batch_size=[], device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        return self._flat(self.inner.reset(), with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(1, 1).to(torch.long)
        td = TensorDict({"agents": TensorDict({"action": action}, batch_size=[1, 1], device=self.device)},
                        batch_size=[1], device=self.device)
        return self._flat(self.inner.step(td).get("next"), with_reward=True)

    def _set_seed(self, seed: int | None) -> None:
        self.inner.set_seed(0 if seed is None else int(seed))


def register_gym_envs(backend: str = "gymnasium") -> list[str]:
    """Register :data:`GYM_IDS` with gymnasium (again: replaced); returns the ids."""
    import gymnasium
    for gym_id, kwargs in GYM_IDS.items():
        if gym_id in gymnasium.registry:
            del gymnasium.registry[gym_id]
        SingleAgentSatelliteEnv.register_gym(gym_id, backend=backend, info_keys=["episode_metrics"],
                                             disable_env_checker=True, **kwargs)
    return list(GYM_IDS)


register_gym_envs()

__all__ = ["SingleAgentSatelliteEnv", "register_gym_envs", "GYM_IDS"]
