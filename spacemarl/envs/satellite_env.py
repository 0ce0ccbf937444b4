"""Batched multi-satellite environment: B worlds x N agents, stepped at once (SPEC 1-4, 6).

Entities are stored in one tensor, agents first, then landmarks (goals), then obstacles:
``state`` [B, E, 4] = (x, y, vx, vy) in core units (L, tau). Nothing loops over worlds, agents
or entities in Python in ``_step`` or ``_reset``. Two interchangeable step implementations
(``backend``): fused numba kernels that make one pass over each world (CPU; spacemarl/envs/fused.py)
and plain torch ops on batch-last views (any device; the reference the kernels are tested against;
spacemarl/envs/satellite_torch.py).
Both compute only task-independent geometry (and which agents are within the goal radius of the goals
they are given); goals, rewards, success and resets come from the task file (spacemarl/envs/tasks/),
through one torch implementation (``_update_goals``, ``_score``, ``_step``, ``_sample_worlds``).
"""
from __future__ import annotations


import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from spacemarl.envs import metrics as M
from spacemarl.envs.config import EnvConfig
from spacemarl.envs.dynamics import LinearStep, ground_step, orbit_step
from spacemarl.envs.sampling import placement_dtype
from spacemarl.envs.satellite_torch import TorchStep
from spacemarl.envs.tasks import Episode, Step, get_task
from spacemarl.envs.units import Units, mean_motion_rad_s, schweighart_sedwick_c
from spacemarl.errors import ConfigError, check_range
from spacemarl.utils.allocator import tune_allocator

AGENT, GOAL, OBSTACLE, NOISE_AGENT = range(4)
ENTITY_TYPES = ("agent", "goal", "obstacle", "noise_agent")
NODE_FEATURES = 6  # [p_j - p_i, v_j - v_i, goal_j - p_i]
# action -> unit thrust direction: 0 none, 1 +x, 2 -x, 3 +y, 4 -y
ACTION_DIRECTIONS = ((0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
CODE_FAITHFUL_MEAN_MOTION = 1.157e-6  # the public code's n, in its own time unit (SPEC 1)
FUSED_DTYPES = (torch.float32, torch.float64)  # what the numba kernels are compiled for
N_ACTIONS = len(ACTION_DIRECTIONS)


class SatelliteEnv(TorchStep, EnvBase):
    """TorchRL env over ``num_envs`` worlds of ``cfg``; see :func:`spacemarl.envs.make_env`."""

    metric_names = M.METRIC_NAMES
    entity_types = ENTITY_TYPES

    def __init__(self, cfg: EnvConfig, num_envs: int = 64, seed: int | None = 0, dtype: torch.dtype = torch.float32,
                 device: str | torch.device = "cpu"):
        cfg.validate()
        check_range("num_envs", num_envs, 1)
        super().__init__(batch_size=torch.Size([num_envs]), device=torch.device(device))
        self.cfg = cfg
        self.dtype = dtype
        self.units = Units(cfg.length_unit_km, cfg.time_unit_s)
        self.n_agents, self.n_landmarks, self.n_obstacles = cfg.n_agents, cfg.n_landmarks, cfg.n_obstacles
        self.n_entities = cfg.n_entities
        self.steps_per_episode = cfg.steps_per_episode
        self.backend = self._choose_backend(cfg.backend)
        # One CPU generator for reset draws and observation noise, whatever the device: a seed gives
        # the same episodes on both backends and every device, and its state (saved by checkpoints)
        # restores every random stream of the env.
        self._rng = torch.Generator()
        self._build_constants()
        self._build_specs()
        self._allocate_state()
        self._fused = None
        if self.backend == "numba":
            from spacemarl.envs.fused import FusedStepper
            self._fused = FusedStepper(self)
        if self.device.type == "cpu":
            tune_allocator()  # each step hands out fresh multi-MB outputs: keep freed blocks for reuse
        self.set_seed(0 if seed is None else seed)

    def _choose_backend(self, backend: str) -> str:
        fused_ok = self.device.type == "cpu" and self.dtype in FUSED_DTYPES
        if backend == "auto":
            return "numba" if fused_ok else "torch"
        if backend == "numba" and not fused_ok:
            raise ConfigError(f"env.backend='numba' needs device 'cpu' and dtype float32 or float64, not "
                              f"device={str(self.device)!r}, dtype={self.dtype}; valid: backend=torch or auto")
        return backend

    # ------------------------------------------------------------------ construction
    def _build_constants(self) -> None:
        cfg, dev, dt = self.cfg, self.device, self.dtype
        L = self.units.length_km
        self.dt = self.units.to_core_time(cfg.dt_s)
        self.accel = self.units.to_core_accel(cfg.thrust_n / cfg.mass_kg)
        self.delta_v_per_burn_mps = cfg.thrust_n / cfg.mass_kg * cfg.dt_s
        self.rho = cfg.sensing_radius_km / L
        # MPE contact forces act on the ground only (0: none)
        self.contact_force = float(cfg.contact_force) if cfg.dynamics == "ground" else 0.0
        self.collision_dist = cfg.collision_distance_km / L
        self.goal_radius = cfg.goal_radius_km / L
        if cfg.physics == "code_faithful":
            self.mean_motion = CODE_FAITHFUL_MEAN_MOTION
        else:
            self.mean_motion = mean_motion_rad_s(cfg.altitude_km) * self.units.time_s
        self.c_j2 = schweighart_sedwick_c(cfg.altitude_km, cfg.inclination_deg) if cfg.dynamics == "cw_j2" else 1.0
        if cfg.dynamics == "ground":
            self.linear: LinearStep = ground_step(cfg.ground_damping, self.dt)
        else:
            self.linear = orbit_step(self.mean_motion, self.c_j2, self.dt)
        self._phi = self.linear.phi.to(dt).to(dev).contiguous()
        self._gamma = self.linear.gamma.to(dt).to(dev).contiguous()
        directions = torch.tensor(ACTION_DIRECTIONS, dtype=dt, device=dev) * self.accel
        self._burn_table = directions @ self._gamma.T  # [5, 4]: state increment of each action
        n, e = self.n_agents, self.n_entities
        ent = torch.arange(e, device=dev)
        is_agent = ent < n
        is_obstacle = ent >= n + self.n_landmarks
        self._types = torch.where(is_agent, AGENT, torch.where(is_obstacle, OBSTACLE, GOAL))
        noise = torch.tensor(cfg.noise_per_agent(), dtype=dt, device=dev)
        self._noise_sigma = noise.view(n, 1, 1) if bool((noise > 0).any()) else None
        if cfg.noise_agent_type:
            self._types[:n] = torch.where(noise > 0, NOISE_AGENT, AGENT)
        not_self = ent.view(1, -1) != torch.arange(n, device=dev).view(-1, 1)  # [N, E]
        # Pair masks [N, E, 1] broadcast over the batch-last geometry tensors.
        self._collide_mask = (not_self & (is_agent | is_obstacle).view(1, -1)).unsqueeze(-1)
        self._agent_agent = (not_self & is_agent.view(1, -1)).unsqueeze(-1)
        # goal_sharing=False hides other agents' goals: keep own goal and non-agent entities.
        self._goal_keep = (~self._agent_agent).to(dt).view(n, e, 1, 1)
        others = [j for i in range(n) for j in range(e) if j != i]
        self._others_flat = torch.tensor(others, dtype=torch.long, device=dev).view(n, e - 1)
        self._ones_n = torch.ones(n, dtype=dt, device=dev)
        # the task file: goals, reward terms, success test, resets (checks that its resets can place
        # the entities)
        self.task = get_task(cfg.task)(self)
        g = self.n_landmarks
        goals_coast = cfg.goal_motion == "natural"
        obstacles_coast = (self.task.obstacle_motion or cfg.obstacle_motion) == "natural"
        self._passive = slice(n, e) if goals_coast and obstacles_coast else slice(n, n + g) if goals_coast \
            else slice(n + g, e) if obstacles_coast else None
        if cfg.dynamics == "ground":
            self._passive = None  # no drift on the ground: passive entities start and stay at rest

    def _build_specs(self) -> None:
        b, n, e, dev, dt = self.batch_size[0], self.n_agents, self.n_entities, self.device, self.dtype
        obs_dim = 6 + (2 * (e - 1) if self.cfg.info_mode == "global" else 0)
        agents = {"observation": Unbounded((b, n, obs_dim), dtype=dt, device=dev)}
        if self.cfg.info_mode == "graph":
            agents["node_features"] = Unbounded((b, n, e, NODE_FEATURES), dtype=dt, device=dev)
            agents["node_type"] = Categorical(len(ENTITY_TYPES), shape=(b, n, e), dtype=torch.long, device=dev)
            agents["edge_mask"] = Binary(n=e, shape=(b, n, e), dtype=torch.bool, device=dev)
            agents["edge_dist"] = Unbounded((b, n, e), dtype=dt, device=dev)
        self.observation_spec = Composite(
            agents=Composite(agents, shape=(b, n), device=dev),
            episode_metrics=Unbounded((b, len(M.METRIC_NAMES)), dtype=dt, device=dev),
            shape=(b,), device=dev)
        self.action_spec = Composite(
            agents=Composite(action=Categorical(N_ACTIONS, shape=(b, n), dtype=torch.long, device=dev), shape=(b, n),
                             device=dev),
            shape=(b,), device=dev)
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded((b, n, 1), dtype=dt, device=dev), shape=(b, n), device=dev),
            shape=(b,), device=dev)
        self.done_spec = Composite(
            done=Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev),
            shape=(b,), device=dev)

    def _allocate_state(self) -> None:
        b, n, e, dev, dt = self.batch_size[0], self.n_agents, self.n_entities, self.device, self.dtype
        # Buffers are batch-first (the fused kernels' layout). The torch path works on batch-last
        # views ([E, 4, B], [N, E, B], ...) so that broadcasting runs over contiguous batch rows, and
        # transposes its outputs to batch-first once.
        self._state = torch.zeros(b, e, 4, dtype=dt, device=dev)
        self.t = torch.zeros(b, dtype=torch.long, device=dev)
        # per-agent episode accumulators, stored channel first (each channel contiguous); ``acc`` [B, N, C]
        self._acc = torch.zeros(M.N_CHANNELS, b, n, dtype=dt, device=dev)
        self.comm_edges = torch.zeros(b, dtype=dt, device=dev)
        self._prev_contact = torch.zeros(b, n, e, dtype=torch.bool, device=dev)
        # the task's goals as of the last observation (a view of the landmarks where they are the goals)
        self._goals = [torch.zeros(b, n, 2, dtype=dt, device=dev)]
        self.edge_t = torch.zeros(n, e, b, dtype=torch.bool, device=dev)  # torch path: last observation's graph
        self.dist_t = torch.zeros(n, e, b, dtype=dt, device=dev)
        self._no_metrics = torch.zeros(b, len(M.METRIC_NAMES), dtype=dt, device=dev)
        # world 0's entity positions [E, 2] per step of the current episode, for render_episode
        self._traj = torch.zeros(self.steps_per_episode + 1, e, 2, dtype=dt, device=dev)
        self._traj_len = [0]  # a list, so that updating it skips nn.Module.__setattr__
        self._make_views()

    # Attributes that are views of other tensors. Pickling copies each view into a storage of its
    # own (deepcopy would not, but goes through the same hooks), so they are left out of the pickled
    # state and made again from their bases.
    _VIEWS = ("_node_type", "_traj_rows", "_world0_pos", "_landmark_pos", "_agent_pos", "_goals", "acc",
              "_reward_acc")

    def _make_views(self) -> None:
        b, n, e = self.batch_size[0], self.n_agents, self.n_entities
        self._node_type = self._types.view(1, 1, e).expand(b, n, e)
        self._traj_rows = self._traj.unbind(0)  # views made once: recording is then a single copy
        self._world0_pos = self._state[0, :, :2]
        self.acc = self._acc.permute(1, 2, 0)
        self._reward_acc = self._acc[M.REWARD]
        self._landmark_pos, self._agent_pos = self._state[:, n:n + self.n_landmarks, :2], self._state[:, :n, :2]
        if not hasattr(self, "_goals"):  # unpickled: goals again from the state
            self._goals = [self.task.goals(self._landmark_pos, self._agent_pos)]

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        self._make_views()
        if self._fused is not None:
            self._fused.attach(self)

    # ------------------------------------------------------------------ TorchRL API
    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed) if seed is not None else 0)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1)
            if bool(mask.all()):
                mask = None
        idx = None if mask is None else mask.nonzero().squeeze(-1)
        m = self.batch_size[0] if idx is None else idx.numel()
        if m > 0:
            fresh = self._sample_worlds(m)
            if idx is None:
                self._state.copy_(fresh)
                self.t.zero_()
                self.acc.zero_()
                self.comm_edges.zero_()
                self._prev_contact.zero_()
            else:
                self._state[idx] = fresh
                self.t[idx] = 0
                self.acc[idx] = 0
                self.comm_edges[idx] = 0
                self._prev_contact[idx] = False
        agents, _ = self._observe()
        if m > 0 and (idx is None or bool((idx == 0).any())):
            self._restart_trajectory()
        return self._pack_observation(agents)

    def _pack_observation(self, agents: dict) -> TensorDictBase:
        """Output of a reset: observations, no metrics, nothing done."""
        false = torch.zeros(self.batch_size[0], 1, dtype=torch.bool, device=self.device)
        return self._pack(agents, self._no_metrics.clone(), false, false.clone(), false.clone())

    def _pack(self, agents: dict, episode_metrics: torch.Tensor, done: torch.Tensor, terminated: torch.Tensor,
              truncated: torch.Tensor) -> TensorDictBase:
        """The output TensorDict (built without validation: every tensor already has its spec's shape)."""
        agents_td = TensorDict._new_unsafe(agents, batch_size=torch.Size((self.batch_size[0], self.n_agents)),
                                           device=self.device)
        return TensorDict._new_unsafe({"agents": agents_td, "episode_metrics": episode_metrics, "done": done,
                                       "terminated": terminated, "truncated": truncated},
                                      batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self._action_indices(tensordict.get(("agents", "action")))
        if self._fused is not None:
            agents, reward, at_goal, done, any_done = self._step_fused(action)
        else:
            agents, reward, at_goal = self._step_torch(action)
            done = (self.t >= self.steps_per_episode).unsqueeze(-1)
            any_done = bool(done.any())
        agents["reward"] = reward
        if any_done:
            acc = self.acc
            success = self.task.success(Episode(acc[..., M.REACHED] > 0, at_goal, acc[..., M.LAST_AWAY],
                                                self.steps_per_episode))
            em = M.episode_metrics(acc, self.comm_edges, at_goal, success, self.steps_per_episode,
                                   self.delta_v_per_burn_mps, self.units.length_km * 1e3)
            metrics = torch.where(done, em, 0.0)
        else:
            metrics = self._no_metrics.clone()
        self._record_world0()
        return self._pack(agents, metrics, done, torch.zeros_like(done), done)

    def _action_indices(self, action: torch.Tensor) -> torch.Tensor:
        """Action indices [B, N] (long) from indices, [B, N, 1] indices or [B, N, 5] one-hot."""
        b, n = self.batch_size[0], self.n_agents
        if action.dim() == 3 and action.shape[-1] == N_ACTIONS:
            action = action.to(torch.uint8).argmax(-1)  # one-hot (bool or numeric)
        elif action.dim() == 3 and action.shape[-1] == 1:
            action = action.squeeze(-1)
        if tuple(action.shape) != (b, n):
            raise ValueError(f"action shape {tuple(action.shape)} is not valid; valid: ({b}, {n}) indices, "
                             f"({b}, {n}, 1) indices or ({b}, {n}, {N_ACTIONS}) one-hot")
        action = action.to(torch.long)
        if self._fused is None:  # the kernel checks the range itself
            bad = action[(action < 0) | (action >= N_ACTIONS)]
            if bad.numel():
                raise ValueError(f"action {int(bad[0])} is out of range; valid: 0..{N_ACTIONS - 1}")
        return action

    def _step_fused(self, action: torch.Tensor) -> tuple[dict, torch.Tensor, torch.Tensor, torch.Tensor, bool]:
        """One step through the numba kernels: (agent outputs, reward, at_goal, done, any done)."""
        self._fused.advance(action)
        self.t.add_(1)  # in place: assigning attributes of an nn.Module is slow
        agents, goal_dist, sc = self._fused.observe(self._update_goals(), self._noise(), True, action)
        reward = self._score(Step(goal_dist, sc.at_goal, sc.first, sc.contacts, action, self.t))
        return agents, reward, sc.at_goal, sc.done, sc.n_done > 0

    def _update_goals(self) -> torch.Tensor:
        """Each agent's goal [B, N, 2] from the task file (its targets, matched): ``goal_pos``."""
        goals = self.task.goals(self._landmark_pos, self._agent_pos)
        self._goals[0] = goals  # a list: assigning an attribute of an nn.Module is slow
        return goals

    def _score(self, step: Step) -> torch.Tensor:
        """The one reward code of both backends: the task file's reward of ``step``, added to the
        reward accumulator and shared as env.reward_sharing says: [B, N, 1]."""
        reward = self.task.reward(step)
        self._reward_acc.add_(reward)
        if self.cfg.reward_sharing == "team":  # (a product with ones: torch's sum over a short last dim is slow)
            return torch.outer(torch.mv(reward, self._ones_n), self._ones_n).unsqueeze(-1)
        return reward.unsqueeze(-1).contiguous()

    def _noise(self) -> torch.Tensor | None:
        """Standard-normal draws [B, N, 4] for the agents' own-state noise (None without noise)."""
        if self._noise_sigma is None:
            return None
        eps = torch.randn(self.batch_size[0], self.n_agents, 4, generator=self._rng, dtype=self.dtype)
        return eps.to(self.device)

    # ------------------------------------------------------------------ mechanics
    def _sample_worlds(self, m: int) -> torch.Tensor:
        """Fresh [m, E, 4] states from the task file's reset (SPEC 1 by default).

        Drawn on CPU from ``self.rng`` (the one sequential sampler, spacemarl/envs/sampling.py, in
        the placement dtype), then moved to the device: the same for both backends and every device.
        """
        fresh = self.task.reset(self, m)
        want = (m, self.n_entities, 4)
        if tuple(fresh.shape) != want or fresh.device.type != "cpu" or fresh.dtype != placement_dtype(self.dtype):
            raise RuntimeError(f"task {self.cfg.task!r}: reset() gave {tuple(fresh.shape)} {fresh.dtype} on "
                               f"{fresh.device}; valid: {want} {placement_dtype(self.dtype)} on cpu")
        return fresh.to(dtype=self.dtype, device=self.device)

    def coasting_states(self, pos: torch.Tensor) -> torch.Tensor:
        """[m, E, 2] positions -> [m, E, 4] states: agents at rest, passive (coasting) entities on
        drift-free relative orbits (x' = 0, y' = -2 n c x), the others at rest."""
        vel = torch.zeros_like(pos)
        if self._passive is not None:
            vel[:, self._passive, 1] = -2.0 * self.mean_motion * self.c_j2 * pos[:, self._passive, 0]
        return torch.cat([pos, vel], -1)

    @property
    def rng(self) -> torch.Generator:
        """The env's one (CPU) random generator: resets and observation noise."""
        return self._rng

    def _observe(self) -> tuple[dict, torch.Tensor]:
        """The agents' observation tensors of the current state, and their true goal distances [B, N]."""
        if self._fused is not None:
            agents, goal_dist, _ = self._fused.observe(self._update_goals(), self._noise(), False)
            return agents, goal_dist
        return self._observe_torch()

    @property
    def state(self) -> torch.Tensor:
        """The state [B, E, 4] (x, y, vx, vy) in core units; writable."""
        return self._state

    @property
    def state_t(self) -> torch.Tensor:
        """Batch-last view [E, 4, B] of the state (the torch path's working layout)."""
        return self._state.permute(1, 2, 0)

    @property
    def goal_pos(self) -> torch.Tensor:
        """Each agent's current goal [B, N, 2] in core units (from the task file, as of the last
        observation; where the landmarks are the goals, a live view of them): clone it to keep a
        snapshot."""
        return self._goals[0]

    def _restart_trajectory(self) -> None:
        """World 0's recorded episode restarts at its current positions."""
        self._traj_len[0] = 0
        self._record_world0()

    def _record_world0(self) -> None:
        k = self._traj_len[0]
        if k <= self.steps_per_episode:
            self._traj_rows[k].copy_(self._world0_pos)
            self._traj_len[0] = k + 1

    # ------------------------------------------------------------------ user helpers
    def physical_state(self) -> dict[str, torch.Tensor]:
        """Current state in km and km/s."""
        n, g = self.n_agents, self.n_landmarks
        L, v = self.units.length_km, self.units.length_km / self.units.time_s
        pos, vel = self.state[..., :2] * L, self.state[..., 2:] * v
        return {"agent_pos": pos[:, :n], "agent_vel": vel[:, :n], "goal_pos": self.goal_pos * L,
                "landmark_pos": pos[:, n:n + g], "obstacle_pos": pos[:, n + g:], "obstacle_vel": vel[:, n + g:]}

    def set_physical_state(self, agent_pos=None, agent_vel=None, landmark_pos=None, obstacle_pos=None,
                           obstacle_vel=None) -> TensorDictBase:
        """Overwrite parts of the state (km, km/s) for hand-built scenes; returns fresh observations."""
        n, g = self.n_agents, self.n_landmarks
        L, v = self.units.length_km, self.units.length_km / self.units.time_s
        conv = lambda x, u: torch.as_tensor(x, dtype=self.dtype, device=self.device) / u  # noqa: E731
        if agent_pos is not None:
            self.state[:, :n, :2] = conv(agent_pos, L)
        if agent_vel is not None:
            self.state[:, :n, 2:] = conv(agent_vel, v)
        if landmark_pos is not None:
            self.state[:, n:n + g, :2] = conv(landmark_pos, L)
        if obstacle_pos is not None:
            self.state[:, n + g:, :2] = conv(obstacle_pos, L)
        if obstacle_vel is not None:
            self.state[:, n + g:, 2:] = conv(obstacle_vel, v)
        agents, _ = self._observe()
        self._restart_trajectory()
        return self._pack_observation(agents)

    def render_episode(self, path: str, world: int = 0) -> str:
        """Write world 0's episode so far as a PNG (or a GIF when ``path`` ends in .gif)."""
        from spacemarl.envs.render import render_trajectory
        if world != 0:
            raise ValueError(f"world={world}: only world 0 is recorded; valid: 0")
        traj = self._traj[:self._traj_len[0]].cpu() * self.units.length_km
        d = (traj.unsqueeze(1) - traj[:, :self.n_agents].unsqueeze(2)).norm(dim=-1)  # [T, N, E]
        edges = (d > 0) & (d < self.cfg.sensing_radius_km)
        return render_trajectory(path, traj, edges, self.n_agents, self.n_landmarks,
                                 self.cfg.sensing_radius_km, self.cfg.collision_distance_km / 2,
                                 self.goal_pos[0].cpu() * self.units.length_km,
                                 title=f"{self.cfg.dynamics} / {self.cfg.task}")

    @property
    def group_map(self) -> dict[str, list[str]]:
        """Agent groups (TorchRL MARL convention): one group ``agents`` of all satellites."""
        return {"agents": [f"agent_{i}" for i in range(self.n_agents)]}

    def get_rng_state(self) -> torch.Tensor:
        """State of the env's random stream (resets, observation noise), for checkpoints."""
        return self._rng.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self._rng.set_state(state)

    def __repr__(self) -> str:
        c = self.cfg
        return (f"SatelliteEnv(dynamics={c.dynamics}, task={c.task}, n_agents={c.n_agents}, "
                f"n_obstacles={c.n_obstacles}, num_envs={self.batch_size[0]}, info_mode={c.info_mode})")
