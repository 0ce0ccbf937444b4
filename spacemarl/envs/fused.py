"""Glue between SatelliteEnv and the fused CPU kernels (spacemarl/envs/cpu_kernels.py).

``FusedStepper`` owns numpy views of the env's constants and buffers, allocates each step's fresh
output tensors, and picks the serial or multi-threaded kernel. Arrays shared with the env are views,
so the env's tensors stay the one source of truth.
"""
from __future__ import annotations

import numba
import torch

from spacemarl.envs import cpu_kernels as K
from spacemarl.envs.config import INFO_MODES, REWARD_VARIANTS

# Worlds per call from which the multi-threaded kernels beat the serial ones (measured on 2 cores).
PARALLEL_MIN_WORLDS = 256


class FusedStepper:
    """Runs one env step or observation as two kernel calls over all worlds."""

    def __init__(self, env) -> None:
        cfg, dt, n, e, b = env.cfg, env.dtype, env.n_agents, env.n_entities, env.batch_size[0]
        self.env = env
        self.n, self.e, self.b = n, e, b
        self.graph = cfg.info_mode == "graph"
        self.obs_dim = env.observation_spec["agents", "observation"].shape[-1]
        np_ = lambda x: x.detach().cpu().contiguous().numpy()  # noqa: E731
        self.phi, self.burn, self.gamma = np_(env._phi), np_(env._burn_table), np_(env._gamma)
        self.collide = np_(env._collide_mask.squeeze(-1))
        self.agent_agent = np_(env._agent_agent.squeeze(-1))
        keep = torch.ones(n, e, dtype=dt) if cfg.goal_sharing else env._goal_keep.view(n, e).cpu()
        self.goal_keep = np_(keep)
        sigma = env._noise_sigma.view(n) if env._noise_sigma is not None else torch.zeros(n, dtype=dt)
        self.sigma = np_(sigma)
        self.no_noise = torch.zeros(0, n, 4, dtype=dt).numpy()
        self.no_goals = torch.zeros(0, n, 2, dtype=dt).numpy()
        self.passive = (env._passive.start, env._passive.stop) if env._passive is not None else (0, 0)
        self.contact_force = float(cfg.contact_force) if cfg.dynamics == "ground" else 0.0
        self.info_mode = INFO_MODES.index(cfg.info_mode)
        self.reward_variant = REWARD_VARIANTS.index(cfg.reward_variant)
        self.rendezvous = cfg.task == "rendezvous"
        self.team = cfg.reward_sharing == "team"
        # env-owned buffers, viewed (not copied)
        self.state = env._state.numpy()
        self.t = env.t.numpy()
        self.acc = env.acc.numpy()
        self.comm = env.comm_edges.numpy()
        self.prev_contact = env._prev_contact.numpy()
        self.step_len = torch.zeros(b, n, dtype=dt).numpy()
        self.scratch = torch.zeros(b, n, 8, dtype=dt).numpy()
        self._empty_graph = (torch.zeros(0, n, e, 6, dtype=dt).numpy(), torch.zeros(0, n, e, dtype=torch.bool).numpy(),
                             torch.zeros(0, n, e, dtype=dt).numpy())

    def _parallel(self) -> bool:
        threads = torch.get_num_threads()
        if threads < 2 or self.b < PARALLEL_MIN_WORLDS:
            return False
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        return True

    def advance(self, action: torch.Tensor) -> None:
        """Step the dynamics of every world in place (agents burn ``action`` [B, N])."""
        env, fn = self.env, K.advance_parallel if self._parallel() else K.advance_serial
        fn(self.state, self.phi, self.burn, self.gamma, action.contiguous().numpy(), self.n, self.passive[0],
           self.passive[1], self.contact_force, env.cfg.contact_margin, self.collide, env.collision_dist,
           self.step_len, self.scratch)

    def observe(self, goals: torch.Tensor | None, noise: torch.Tensor | None, score: bool,
                action: torch.Tensor | None = None) -> tuple[dict, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Fresh observation tensors; with ``score``, also the reward [B, N, 1] and at-goal flags [B, N].

        Returns (agents dict, goal distance [B, N], reward, at_goal).
        """
        env, b, n, e, dt = self.env, self.b, self.n, self.e, self.env.dtype
        obs = torch.empty(b, n, self.obs_dim, dtype=dt)
        goal_dist = torch.empty(b, n, dtype=dt)
        agents = {"observation": obs}
        if self.graph:
            feat = torch.empty(b, n, e, 6, dtype=dt)
            edge = torch.empty(b, n, e, dtype=torch.bool)
            edist = torch.empty(b, n, e, dtype=dt)
            agents.update(node_features=feat, node_type=env._node_type, edge_mask=edge, edge_dist=edist)
            graph_np = (feat.numpy(), edge.numpy(), edist.numpy())
        else:
            graph_np = self._empty_graph
        reward = torch.empty(b, n, 1, dtype=dt) if score else torch.empty(0, n, 1, dtype=dt)
        at_goal = torch.empty(b, n, dtype=torch.bool) if score else torch.empty(0, n, dtype=torch.bool)
        act = action.contiguous().numpy() if action is not None else self.t.reshape(-1, 1)[:0]
        fn = K.observe_parallel if self._parallel() else K.observe_serial
        fn(self.state, self.no_goals if goals is None else goals.contiguous().numpy(), goals is None, n,
           self.no_noise if noise is None else noise.contiguous().numpy(), self.sigma, self.info_mode,
           self.goal_keep, env.rho, obs.numpy(), *graph_np, goal_dist.numpy(),
           score, self.t, self.acc, self.comm, self.prev_contact, self.collide, self.agent_agent,
           act, self.step_len, env.collision_dist, env.goal_radius, self.rendezvous, self.reward_variant,
           float(env.cfg.goal_bonus), float(env.cfg.collision_penalty),
           env.cfg.distance_clip_km / env.units.length_km, self.team, reward.numpy(), at_goal.numpy(),
           self.scratch)
        return agents, goal_dist, (reward if score else None), (at_goal if score else None)
