"""Asynchronous Cooperative Navigation (SPEC 7, thesis chapter 4): the satellite env, wrapped.

``AsyncSatelliteEnv`` holds a :class:`~spacemarl.envs.satellite_env.SatelliteEnv` (the section 2-3
env: dynamics, observations, graph, rewards, metrics) and adds, per world and agent, batched:

* intervals: mu_i ~ U{1..mu_max} at reset (``mu_resample=action``: a fresh draw at every action);
  agent i is due at t = 0, mu_i, 2 mu_i, ... and, with ``max_active: k``, at most k due agents act
  at a step (longest waiting first), the others are deferred by one step;
* masks, in every observation: ``("agents", "active")`` (acts at this step) and
  ``("agents", "valid")`` (still in the episode: not yet at its goal);
* actions: an inactive or finished agent's action is replaced by null (0) before the inner step, so
  it coasts on CW (a finished agent keeps colliding);
* the masked graph: agent-agent edges only between two agents acting at t; a finished agent has no
  edge at all; f_comm (``comm_frequency``) counts the masked agent-agent edges;
* rewards: what an active agent receives at its decision step is a sum over S(t) of the inner
  per-agent rewards R_j(t) (``share: team`` all agents, ``active`` the agents acting at t), dropped
  between decisions unless ``between_decisions: accumulate`` (then every valid agent receives the
  sum at every step, and the learner adds those between two decisions to the earlier one).

The env's random draws (intervals, tie order) come from the inner env's one CPU generator, so the
env seed fixes them and ``get_rng_state``/``set_rng_state`` restore them with the reset draws.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical
from torchrl.envs import EnvBase

from spacemarl.envs import metrics as M
from spacemarl.envs import schedule
from spacemarl.envs.config import EnvConfig
from spacemarl.envs.satellite_env import SatelliteEnv
from spacemarl.errors import ConfigError, check_choice, check_range

MU_RESAMPLE = ("episode", "action")
SHARE = ("team", "active")
BETWEEN_DECISIONS = ("drop", "accumulate")
COMM = M.METRIC_NAMES.index("comm_frequency")


@dataclass
class AsyncEnvConfig(EnvConfig):
    """The satellite env's settings plus SPEC 7's asynchronous ones (``env=async_satellite``).

    ``reward_sharing`` is not used (``share`` replaces it) and must stay ``team``.
    """

    episode_length: int = 125  # SPEC 7: 125-step episodes
    # SPEC 7 silent on obstacles: chosen none, as MPE's Cooperative Navigation (N agents, N landmarks);
    # #col counts agent-agent contacts then
    n_obstacles: int = 0
    # SPEC 7 / thesis Table 4.5: AsyncCoMARL's reward is single goal-reaching + active sharing
    reward_variant: str = "single"
    mu_max: int = 5  # intervals mu_i uniform on {1..mu_max}
    mu_resample: str = "episode"  # episode: one draw per episode; action: a fresh draw at each action
    max_active: int = 0  # at most this many agents act at a step (0: no limit)
    share: str = "active"  # S(t) of the stored reward: team (all agents) or active (agents acting at t)
    between_decisions: str = "drop"  # rewards between an agent's decisions: drop or accumulate
    # SPEC 7: the arena side (agent_spawn_km, target_spawn_km) scales with sqrt(n_agents / 3)
    scale_arena: bool = True

    def describe(self) -> str:
        return super().describe() + f", async mu<={self.mu_max}" + (f", k={self.max_active}" if self.max_active else "")

    def inner_config(self) -> EnvConfig:
        """The wrapped satellite env's EnvConfig: same settings, arena scaled, per-agent rewards."""
        base = {f.name: getattr(self, f.name) for f in fields(EnvConfig)}
        if self.scale_arena:
            s = math.sqrt(self.n_agents / 3.0)
            base["agent_spawn_km"] = self.agent_spawn_km * s
            base["target_spawn_km"] = self.target_spawn_km * s
        base["reward_sharing"] = "individual"  # the wrapper shares them over S(t)
        return EnvConfig(**base)

    def validate(self) -> "AsyncEnvConfig":
        p = "env."
        check_range(p + "mu_max", self.mu_max, 1)
        check_choice(p + "mu_resample", self.mu_resample, MU_RESAMPLE)
        check_range(p + "max_active", self.max_active, 0)
        check_choice(p + "share", self.share, SHARE)
        check_choice(p + "between_decisions", self.between_decisions, BETWEEN_DECISIONS)
        if self.reward_sharing != "team":
            raise ConfigError(f"env.reward_sharing={self.reward_sharing!r} is not used by env=async_satellite; "
                              f"valid: team (set env.share: {', '.join(SHARE)})")
        if self.task != "rendezvous":
            # SPEC 7 silent on other tasks: chosen Cooperative Navigation only (an agent is finished
            # at its own goal, which formation tasks' re-matched goals do not define)
            raise ConfigError(f"env.task={self.task!r} is not valid for env=async_satellite; choose one of: "
                              "rendezvous")
        super().validate()
        self.inner_config().validate()  # the scaled arena must still place the entities
        return self


class AsyncSatelliteEnv(EnvBase):
    """TorchRL env over ``num_envs`` asynchronous worlds of ``cfg`` (SPEC 7)."""

    metric_names = M.METRIC_NAMES

    def __init__(self, cfg: AsyncEnvConfig, num_envs: int = 64, seed: int | None = 0,
                 dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"):
        cfg.validate()
        check_range("num_envs", num_envs, 1)
        super().__init__(batch_size=torch.Size([num_envs]), device=torch.device(device))
        self.cfg = cfg
        self.dtype = dtype
        self.inner = SatelliteEnv(cfg.inner_config(), num_envs=num_envs, seed=seed, dtype=dtype, device=device)
        inner = self.inner
        self.n_agents, self.n_landmarks, self.n_obstacles = inner.n_agents, inner.n_landmarks, inner.n_obstacles
        self.n_entities, self.units, self.rho = inner.n_entities, inner.units, inner.rho
        self.entity_types = inner.entity_types
        self.steps_per_episode = inner.steps_per_episode
        self.delta_v_per_burn_mps = inner.delta_v_per_burn_mps
        b, n, dev = num_envs, self.n_agents, self.device
        self.observation_spec = inner.observation_spec.clone()
        for mask in ("active", "valid"):
            self.observation_spec["agents"][mask] = Categorical(2, shape=(b, n), dtype=torch.bool, device=dev)
        self.action_spec = inner.action_spec.clone()
        self.reward_spec = inner.reward_spec.clone()
        self.done_spec = inner.done_spec.clone()
        # Per-world schedule state, in a dict (assigning attributes of an nn.Module is slow).
        long = dict(dtype=torch.long, device=dev)
        self._s = {
            "mu": torch.ones(b, n, **long),  # current interval of each agent
            "next_due": torch.zeros(b, n, **long),  # the step at which it is next due
            # SPEC 7 silent on ties between due agents that waited equally long under max_active:
            # chosen a random priority order per world, drawn at reset (no agent index always first)
            "rank": torch.arange(n, **long).expand(b, n).clone(),
            "active": torch.ones(b, n, dtype=torch.bool, device=dev),
            "valid": torch.ones(b, n, dtype=torch.bool, device=dev),
            "comm": torch.zeros(b, dtype=dtype, device=dev),  # masked agent-agent edges so far
            "counted": torch.zeros(b, dtype=dtype, device=dev),  # of them, the current observation's
        }
        self._ones_n = torch.ones(n, dtype=dtype, device=dev)
        # learners: rewards at an agent's valid steps between two decisions belong to the earlier one
        self.rewards_between_decisions = cfg.between_decisions == "accumulate"
        self.set_seed(0 if seed is None else seed)

    # ------------------------------------------------------------------ TorchRL API
    def _set_seed(self, seed: int | None) -> None:
        self.inner._set_seed(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        out = self.inner._reset(tensordict)  # draws the worlds first, then this wrapper draws intervals
        s, b, n = self._s, self.batch_size[0], self.n_agents
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1)
            if bool(mask.all()):
                mask = None
        idx = torch.arange(b, device=self.device) if mask is None else mask.nonzero().squeeze(-1)
        m = idx.numel()
        if m > 0:
            rng = self.inner.rng
            s["mu"][idx] = schedule.draw_intervals((m, n), self.cfg.mu_max, rng, self.device)
            s["rank"][idx] = schedule.draw_priority((m, n), rng, self.device)
            s["next_due"][idx] = 0
            s["valid"][idx] = True
            s["comm"][idx] = 0.0
        self._schedule()
        agents = out.get("agents")
        edges = self._mask_graph(agents)
        if m > 0:
            s["comm"].index_add_(0, idx, edges[idx])
            s["counted"][idx] = edges[idx]
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s, cfg = self._s, self.cfg
        action = self.inner._action_indices(tensordict.get(("agents", "action")))
        active = s["active"]
        t = self.inner.t.unsqueeze(-1)  # the step the agents act at
        # inactive and finished agents: null action (no thrust), whatever the policy gave
        action = torch.where(active, action, 0)
        # SPEC 7 silent on the schedule after a deferral: chosen the next decision mu_i after the
        # actual (deferred) one, not on the original grid
        s["next_due"].copy_(schedule.next_due_after(t, s["next_due"], active, s["mu"]))
        if cfg.mu_resample == "action":
            # a fresh interval at each action, used from the agent's next decision on (the first
            # interval is the reset draw)
            fresh = schedule.draw_intervals(active.shape, cfg.mu_max, self.inner.rng, self.device)
            s["mu"].copy_(torch.where(active, fresh, s["mu"]))
        inner_td = TensorDict._new_unsafe(
            {"agents": TensorDict._new_unsafe({"action": action}, batch_size=active.shape, device=self.device)},
            batch_size=self.batch_size, device=self.device)
        out = self.inner._step(inner_td)
        agents = out.get("agents")
        agents.set("reward", self._share(agents.get("reward").squeeze(-1), active).unsqueeze(-1))
        # an agent that reached its goal is finished for the rest of the episode
        s["valid"].copy_(self.inner.acc[..., M.REACHED] == 0)
        self._schedule()
        edges = self._mask_graph(agents)
        done = out.get("done")
        if bool(done.any()):
            # SPEC 7 silent on which graphs f_comm counts: chosen the T graphs the decisions see
            # (t = 0..T-1), not the final observation's
            em = out.get("episode_metrics")
            n = self.n_agents
            comm = s["comm"] / (n * (n - 1) * self.steps_per_episode) if n > 1 else torch.zeros_like(s["comm"])
            em[:, COMM] = torch.where(done.squeeze(-1), comm, 0.0)
            edges = torch.where(done.squeeze(-1), 0.0, edges)
        s["comm"].add_(edges)
        s["counted"].copy_(edges)
        return out

    # ------------------------------------------------------------------ rules
    def _schedule(self) -> None:
        """``active`` [B, N] at the inner env's current step from the schedule state (pure)."""
        s = self._s
        # due agents that waited longest first, ties by the world's random rank; the others are
        # deferred by one step (spacemarl.envs.schedule, shared with env=rover_tower)
        s["active"].copy_(schedule.active_agents(self.inner.t.unsqueeze(-1), s["next_due"], s["valid"], s["rank"],
                                                 self.cfg.max_active))

    def _mask_graph(self, agents: TensorDictBase) -> torch.Tensor:
        """Set the masks and the masked graph in ``agents`` (the inner observation, in place);
        returns the directed agent-agent edges present per world [B]."""
        s, n = self._s, self.n_agents
        active, valid = s["active"], s["valid"]
        both = active.unsqueeze(-1) & active.unsqueeze(-2)  # [B, N(receiver), N(sender)]
        if "edge_mask" in agents.keys():
            edge = agents.get("edge_mask")
            aa = edge[..., :n] & both
            edge = torch.cat([aa, edge[..., n:] & valid.unsqueeze(-1)], -1)
            agents.set("edge_mask", edge)
        else:  # no graph in the observation: the same edges from the positions
            pos = self.inner.state[:, :n, :2]
            d = torch.cdist(pos, pos)
            aa = (d > 0) & (d < self.rho) & both
        agents.set("active", active.clone())
        agents.set("valid", valid.clone())
        return aa.sum((1, 2)).to(self.dtype)

    def _share(self, r: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """What each agent receives this step [B, N] from the inner per-agent rewards ``r`` [B, N]
        (R_j(t)) and the agents ``active`` at t (SPEC 7, eq 4.2 with Alg. 1's storage)."""
        if self.cfg.share == "team":
            total = torch.mv(r, self._ones_n)  # S(t): every agent, finished ones included
        else:
            total = (r * active).sum(-1)  # S(t): the agents acting at t
        # SPEC 7 silent on what an agent receives while it is not acting: chosen 0 (learners train
        # on valid & active entries only)
        total = total.unsqueeze(-1).expand_as(r)
        if self.cfg.between_decisions == "drop":
            return torch.where(active, total, 0.0)
        # accumulate: every valid agent receives S(t)'s sum at every step; a learner adds the rewards
        # between two of an agent's decisions to the earlier one (``rewards_between_decisions``,
        # spacemarl.training.ppo_update.masked_gae's ``carry``), the semi-MDP reward of that decision.
        # SPEC 7 silent on the window: chosen [t_k, t_{k+1}) (the steps the decision at t_k governs,
        # this one included); a finished agent's rewards stop when it finishes.
        return torch.where(self._s["valid"], total, 0.0)

    # ------------------------------------------------------------------ user helpers
    @property
    def intervals(self) -> torch.Tensor:
        """Each agent's current interval mu_i [B, N] (long); writable in place (hand-built scenes)."""
        return self._s["mu"]

    @property
    def priority(self) -> torch.Tensor:
        """Each world's tie order [B, N] under max_active (rank 0 first among equally long waits);
        writable in place (hand-built scenes)."""
        return self._s["rank"]

    @property
    def state(self) -> torch.Tensor:
        return self.inner.state

    @property
    def goal_pos(self) -> torch.Tensor:
        return self.inner.goal_pos

    @property
    def acc(self) -> torch.Tensor:
        return self.inner.acc

    @property
    def t(self) -> torch.Tensor:
        return self.inner.t

    def physical_state(self) -> dict[str, torch.Tensor]:
        return self.inner.physical_state()

    def set_physical_state(self, **kwargs) -> TensorDictBase:
        """Overwrite parts of the state (km, km/s; see SatelliteEnv.set_physical_state); fresh
        observations with the current masks."""
        out = self.inner.set_physical_state(**kwargs)
        s = self._s
        self._schedule()
        edges = self._mask_graph(out.get("agents"))
        s["comm"].add_(edges - s["counted"])  # f_comm counts the graph of the scene, not the replaced one
        s["counted"].copy_(edges)
        return out

    def render_episode(self, path: str, world: int = 0) -> str:
        return self.inner.render_episode(path, world)

    @property
    def group_map(self) -> dict[str, list[str]]:
        return self.inner.group_map

    def get_rng_state(self) -> torch.Tensor:
        """State of the env's one random stream (resets, noise, intervals), for checkpoints."""
        return self.inner.get_rng_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self.inner.set_rng_state(state)

    def __repr__(self) -> str:
        c = self.cfg
        return (f"AsyncSatelliteEnv(dynamics={c.dynamics}, n_agents={c.n_agents}, n_obstacles={c.n_obstacles}, "
                f"num_envs={self.batch_size[0]}, mu_max={c.mu_max}, max_active={c.max_active}, share={c.share}, "
                f"between_decisions={c.between_decisions}, reward_variant={c.reward_variant})")
