"""PettingZoo export: one world of :class:`~spacemarl.envs.SatelliteEnv` as a ``pettingzoo.ParallelEnv``.

    from spacemarl.envs.pettingzoo_env import parallel_env
    env = parallel_env(dynamics="cw", task="rendezvous", n_agents=3, n_obstacles=3, info_mode="local")
    obs, infos = env.reset(seed=0)
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: env.action_space(a).sample() for a in env.agents})

Agents are ``agent_0 ... agent_{n-1}``; each acts with ``Discrete(5)`` (the env's action encoding:
null, +x, -x, +y, -y burns) and observes, in numpy float32 (float64 with ``dtype=torch.float64``):

* ``info_mode=local|global``: a ``Box`` of the env's ``observation`` row for that agent;
* ``info_mode=graph``: a ``Dict`` of ``observation``, ``node_features`` [E, 6], ``node_type`` [E]
  (``MultiDiscrete``), ``edge_mask`` [E] (``MultiBinary``) and ``edge_dist`` [E].

Every episode runs ``steps_per_episode`` steps and ends by truncation for all agents at once (the
env has no early termination); the last step's ``infos[agent]["episode_metrics"]`` holds the
episode's metrics (``spacemarl.envs.METRIC_NAMES``). ``state()`` is the world's entity states
[E, 4]. Needs the ``pettingzoo`` extra (``pip install 'spacemarl[pettingzoo]'``).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from spacemarl.envs.config import EnvConfig
from spacemarl.envs.satellite_env import ENTITY_TYPES, NODE_FEATURES, SatelliteEnv
from spacemarl.errors import ConfigError

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError(f"spacemarl.envs.pettingzoo_env needs the 'pettingzoo' extra ({e}); install it with: "
                      "pip install 'spacemarl[pettingzoo]'") from e

N_ACTIONS = 5


class SatelliteParallelEnv(ParallelEnv):
    """One world of a :class:`SatelliteEnv` (``num_envs=1``) behind PettingZoo's parallel API."""

    metadata = {"name": "spacemarl_satellite_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, cfg: EnvConfig | None = None, seed: int = 0, dtype: torch.dtype = torch.float32,
                 **overrides: Any):
        if cfg is None:
            cfg = EnvConfig.from_kwargs(**overrides)
        elif overrides:
            raise ConfigError(f"give either cfg or EnvConfig fields, not both (got cfg and {sorted(overrides)})")
        self.cfg = cfg.validate()
        self.env = SatelliteEnv(self.cfg, num_envs=1, seed=seed, dtype=dtype, device="cpu")
        self.render_mode = None
        self.possible_agents = [f"agent_{i}" for i in range(self.cfg.n_agents)]
        self.agents: list[str] = []
        self._np_dtype = np.float32 if dtype == torch.float32 else np.float64
        self._keys = [k for k in ("observation", "node_features", "node_type", "edge_mask", "edge_dist")
                      if k in self.env.observation_spec["agents"].keys()]
        self._obs_space = self._make_observation_space()
        self._act_space = spaces.Discrete(N_ACTIONS)
        self._last: TensorDict | None = None

    # ---------------------------------------------------------------- spaces
    def _make_observation_space(self) -> spaces.Space:
        spec = self.env.observation_spec["agents"]
        e = self.env.n_entities
        inf = np.inf
        box = {k: spaces.Box(-inf, inf, shape=tuple(spec[k].shape[2:]), dtype=self._np_dtype)
               for k in ("observation", "node_features", "edge_dist") if k in self._keys}
        if self.cfg.info_mode != "graph":
            return box["observation"]
        assert spec["node_features"].shape[-1] == NODE_FEATURES
        return spaces.Dict({**box, "node_type": spaces.MultiDiscrete(np.full(e, len(ENTITY_TYPES), dtype=np.int64)),
                            "edge_mask": spaces.MultiBinary(e)})

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    # ---------------------------------------------------------------- API
    def _agent_obs(self, agents_td: TensorDict, i: int) -> Any:
        row = {}
        for k in self._keys:
            v = agents_td.get(k)[0, i].numpy()
            if k in ("observation", "node_features", "edge_dist"):
                v = v.astype(self._np_dtype, copy=True)
            elif k == "node_type":
                v = v.astype(np.int64, copy=True)
            else:  # edge_mask
                v = v.astype(np.int8, copy=True)
            row[k] = v
        return row if self.cfg.info_mode == "graph" else row["observation"]

    def _observations(self, agents_td: TensorDict) -> dict[str, Any]:
        return {a: self._agent_obs(agents_td, i) for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self.env.set_seed(int(seed))
        out = self.env.reset()
        self._last = out
        self.agents = list(self.possible_agents)
        return self._observations(out.get("agents")), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() after the episode ended; call reset()")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.possible_agents]
        if missing or unknown:
            raise ValueError(f"actions must name every live agent once: missing {missing}, unknown {unknown}; "
                             f"agents: {self.agents}")
        act = torch.tensor([[int(actions[a]) for a in self.possible_agents]], dtype=torch.long)
        bad = [(a, int(actions[a])) for a in self.possible_agents if not 0 <= int(actions[a]) < N_ACTIONS]
        if bad:
            raise ValueError(f"actions {bad} out of range; valid: 0..{N_ACTIONS - 1} (Discrete({N_ACTIONS}))")
        td = TensorDict({"agents": TensorDict({"action": act}, batch_size=[1, self.cfg.n_agents])}, batch_size=[1])
        nxt = self.env.step(td).get("next")
        self._last = nxt
        agents_td = nxt.get("agents")
        obs = self._observations(agents_td)
        reward = agents_td.get("reward")[0, :, 0]
        rewards = {a: float(reward[i]) for i, a in enumerate(self.possible_agents)}
        done = bool(nxt.get("done")[0, 0])
        terminated = bool(nxt.get("terminated")[0, 0])
        truncated = bool(nxt.get("truncated")[0, 0])
        terms = {a: terminated for a in self.possible_agents}
        truncs = {a: truncated and not terminated for a in self.possible_agents}
        infos: dict[str, dict] = {a: {} for a in self.possible_agents}
        if done:
            metrics = dict(zip(self.env.metric_names, nxt.get("episode_metrics")[0].tolist()))
            for a in self.possible_agents:
                infos[a]["episode_metrics"] = metrics
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        """The world's entity states [E, 4] (position, velocity; core units)."""
        return self.env.state[0].numpy().astype(self._np_dtype, copy=True)

    def state_space(self) -> spaces.Space:  # pragma: no cover - trivial
        return spaces.Box(-np.inf, np.inf, shape=(self.env.n_entities, 4), dtype=self._np_dtype)

    def render(self) -> None:
        return None

    def close(self) -> None:
        pass


def parallel_env(cfg: EnvConfig | None = None, seed: int = 0, **overrides: Any) -> SatelliteParallelEnv:
    """PettingZoo's constructor convention: ``parallel_env(**EnvConfig fields)``."""
    return SatelliteParallelEnv(cfg, seed=seed, **overrides)


__all__ = ["SatelliteParallelEnv", "parallel_env"]
