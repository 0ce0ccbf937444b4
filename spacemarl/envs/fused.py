"""Glue between SatelliteEnv and the fused CPU kernels (spacemarl/envs/cpu_kernels.py).

``FusedStepper`` owns numpy views of the env's constants and buffers, allocates each step's fresh
output tensors, and picks the serial or multi-threaded kernel. Arrays shared with the env are views,
so the env's tensors stay the one source of truth.
"""
from __future__ import annotations

import contextlib
import threading
from typing import NamedTuple

import numba
import numpy as np
import torch

from spacemarl.envs import cpu_kernels as K
from spacemarl.envs.config import INFO_MODES

# Worlds per call from which the multi-threaded kernels beat the serial ones (measured on 2 cores).
PARALLEL_MIN_WORLDS = 256
# numba's default (workqueue) thread pool must not run two parallel kernels at once: envs stepped
# from several Python threads take turns for the multi-threaded kernels.
_PARALLEL_LOCK = threading.Lock()
_NO_LOCK = contextlib.nullcontext()


class Scored(NamedTuple):
    """What a step adds to an observation, per agent [B, N]: within the goal radius, there for the
    first time this episode, contacts (float); and done [B, 1], the done count."""

    at_goal: torch.Tensor
    first: torch.Tensor
    contacts: torch.Tensor
    done: torch.Tensor
    n_done: int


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
        self.passive = (env._passive.start, env._passive.stop) if env._passive is not None else (0, 0)
        self.info_mode = INFO_MODES.index(cfg.info_mode)
        # Mutable buffers: the env's (state, step counters, accumulators, contacts) and our own. The
        # kernels see numpy views of them, made by _bind() and remade after a copy or unpickling.
        self._buffers = {"step_len": torch.zeros(b, n, dtype=dt), "scratch": torch.zeros(b, n, 6, dtype=dt),
                         "goal_dist": torch.zeros(b, n, dtype=dt), "contacts": torch.zeros(b, n, dtype=dt),
                         "at_goal": torch.zeros(b, n, dtype=torch.bool), "first": torch.zeros(b, n, dtype=torch.bool)}
        self.attach(env)
        self.no_action = torch.zeros(0, n, dtype=torch.long).numpy()
        self.np_dtype = self.state.dtype
        # distance thresholds in the state's dtype: the comparisons then match the torch path exactly
        self.rho, self.collision_dist, self.goal_radius = (self.np_dtype.type(x) for x in
                                                            (env.rho, env.collision_dist, env.goal_radius))
        self._empty_graph = (torch.zeros(0, n, e, 6, dtype=dt).numpy(), torch.zeros(0, n, e, dtype=torch.bool).numpy(),
                             torch.zeros(0, n, e, dtype=dt).numpy())

    def attach(self, env) -> None:
        """Share ``env``'s mutable buffers (at construction, and again after the env is copied or unpickled)."""
        self.env = env
        self._buffers.update(state=env._state, t=env.t, acc=env._acc, comm=env.comm_edges,
                             prev_contact=env._prev_contact)
        self._make_views()
        self._bind()

    def _make_views(self) -> None:
        self.goal_dist_t, self.contacts_t = self._buffers["goal_dist"], self._buffers["contacts"]
        self.at_goal_t, self.first_t = self._buffers["at_goal"], self._buffers["first"]

    def _bind(self) -> None:
        for name, tensor in self._buffers.items():
            setattr(self, name, tensor.numpy())
        self._bound = True

    def __getstate__(self) -> dict:
        # numpy views and tensor views would be copied apart from their bases: leave them out, remake them
        state = {k: v for k, v in self.__dict__.items() if k not in self._buffers and not k.endswith("_t")}
        state["_bound"] = False
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()

    def _parallel(self) -> bool:
        threads = torch.get_num_threads()
        if threads < 2 or self.b < PARALLEL_MIN_WORLDS:
            return False
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        return True

    def advance(self, action: torch.Tensor) -> None:
        """Step the dynamics of every world in place (agents burn ``action`` [B, N]).

        An action outside 0..4 raises ValueError and leaves every world unstepped.
        """
        if not self._bound:
            self._bind()
        env, parallel = self.env, self._parallel()
        act = action.contiguous()
        kernel = K.advance_parallel if parallel else K.advance_serial
        with _PARALLEL_LOCK if parallel else _NO_LOCK:
            bad = kernel(self.state, self.phi, self.burn, self.gamma, act.numpy(), self.n, self.passive[0],
                         self.passive[1], env.contact_force, env.cfg.contact_margin, self.collide,
                         self.collision_dist, self.step_len, self.scratch)
        if bad >= 0:
            world, agent = divmod(int(bad), self.n)
            raise ValueError(f"action {int(act.view(-1)[bad])} of agent {agent} in world {world} is out of range; "
                             f"valid: 0..{self.burn.shape[0] - 1}")

    def observe(self, goals: torch.Tensor, noise: torch.Tensor | None, score: bool,
                action: torch.Tensor | None = None) -> tuple[dict, torch.Tensor, Scored | None]:
        """Fresh observation tensors of every world, whose agents' goals are ``goals`` [B, N, 2]; with
        ``score`` (a step), also arrivals, contacts, the backend's accumulators and done flags.

        Returns (agents dict, goal distance [B, N], Scored or None); the goal distances, arrivals and
        contacts are reused buffers, valid until the next call.
        """
        if not self._bound:
            self._bind()
        env, b, n, e, dt = self.env, self.b, self.n, self.e, self.np_dtype
        # numpy allocation + torch.from_numpy: a third of the cost of torch.empty + .numpy()
        obs = np.empty((b, n, self.obs_dim), dt)
        agents = {"observation": torch.from_numpy(obs)}
        if self.graph:
            graph_np = (np.empty((b, n, e, 6), dt), np.empty((b, n, e), np.bool_), np.empty((b, n, e), dt))
            agents.update(node_features=torch.from_numpy(graph_np[0]), node_type=env._node_type,
                          edge_mask=torch.from_numpy(graph_np[1]), edge_dist=torch.from_numpy(graph_np[2]))
        else:
            graph_np = self._empty_graph
        done = np.empty((b, 1) if score else (0, 1), np.bool_)
        act = action.contiguous().numpy() if action is not None else self.no_action
        parallel = self._parallel()
        kernel = K.observe_parallel if parallel else K.observe_serial
        noise_np = self.no_noise if noise is None else noise.contiguous().numpy()
        with _PARALLEL_LOCK if parallel else _NO_LOCK:
            n_done = kernel(self.state, goals.numpy(), n, noise_np, self.sigma, self.info_mode,
                            self.goal_keep, self.rho, obs, *graph_np,
                            score, self.t, self.acc, self.comm, self.prev_contact, self.collide, self.agent_agent,
                            act, self.step_len, self.collision_dist, self.goal_radius, self.goal_dist, self.at_goal,
                            self.first, self.contacts, env.steps_per_episode, done)
        if not score:
            return agents, self.goal_dist_t, None
        return agents, self.goal_dist_t, Scored(self.at_goal_t, self.first_t, self.contacts_t, torch.from_numpy(done),
                                                int(n_done))
