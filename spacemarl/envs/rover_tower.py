"""Rover-Tower (SPEC 7; Iqbal & Sha 2019): rovers that cannot see, towers that cannot move.

The MAAC repository's scenario ``envs/mpe_scenarios/multi_speaker_listener.py`` (4 "listeners",
4 "speakers", 6 landmarks), batched over worlds and agents, with two agent groups:

* ``rovers`` (n_pairs): movable, silent; observation [tower one-hot n_pairs, last tower message 5,
  own pos 2, own vel 2]; actions 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y (MPE's discrete action order).
* ``towers`` (n_pairs): immovable; observation [rover one-hot n_pairs, rover pos 2, goal pos 2];
  action: one of 5 messages, delivered (one-hot) in its rover's next observation.

Each episode pairs towers and rovers at random and gives each pair an independent goal landmark
(two pairs may share one). Both members of a pair receive -|rover - goal|^2, +10 while
|rover - goal|^2 < 0.1725 (= 1.5 (0.075 + 0.04), the rover and landmark sizes). MPE physics:
v <- v (1 - damping) + a dt, |v| clipped to max_speed, p <- p + v dt.

``groups: single`` puts the 2n agents (rovers first) in one group ``agents`` whose observations share
one block layout [is_rover, is_tower, rover observation, tower observation] (the other class's block
zero), so one network serves both classes; ``info_mode: graph`` (single only) adds each agent's graph
over the 2n agents with one edge, from its partner, when both act (the keys of the satellite env's
graph mode: ``node_features`` = every agent's observation, ``node_type``, ``edge_mask``, ``edge_dist``).

``mode: async``: every agent (rovers and towers alike) acts on SPEC 7's schedule
(:mod:`spacemarl.envs.schedule`); an inactive rover applies no force (coasts), a message passes
only when both members of its pair act at t; f_comm counts the pair channels that pass.

Metrics (``metric_names``): success_rate (every rover within sqrt(0.1725) of its goal at some
step), success_end_rate, episode_fraction (SPEC 6 T over the rovers), reward (the pairs' rewards
summed over pairs and steps), reward_per_agent (per agent: each pair's two members receive the
same), comm_frequency. Collisions are left out: the task has none (SPEC 7, thesis 703).
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from spacemarl.envs import schedule
from spacemarl.envs.rover_tower_config import METRIC_NAMES, N_ACTIONS, N_MESSAGES, RoverTowerConfig
from spacemarl.errors import check_range


def _action_indices(action: torch.Tensor, b: int, n: int, group: str) -> torch.Tensor:
    """Indices [B, n] (long) from indices, [B, n, 1] indices or [B, n, 5] one-hot."""
    if action.dim() == 3 and action.shape[-1] == N_ACTIONS:
        action = action.to(torch.uint8).argmax(-1)
    elif action.dim() == 3 and action.shape[-1] == 1:
        action = action.squeeze(-1)
    if tuple(action.shape) != (b, n):
        raise ValueError(f"{group} action shape {tuple(action.shape)} is not valid; valid: ({b}, {n}) indices, "
                         f"({b}, {n}, 1) indices or ({b}, {n}, {N_ACTIONS}) one-hot")
    action = action.to(torch.long)
    bad = action[(action < 0) | (action >= N_ACTIONS)]
    if bad.numel():
        raise ValueError(f"{group} action {int(bad[0])} is out of range; valid: 0..{N_ACTIONS - 1}")
    return action


class RoverTowerEnv(EnvBase):
    """TorchRL env over ``num_envs`` Rover-Tower worlds (SPEC 7), groups ``rovers`` and ``towers``."""

    metric_names = METRIC_NAMES

    def __init__(self, cfg: RoverTowerConfig, num_envs: int = 64, seed: int | None = 0,
                 dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"):
        cfg.validate()
        check_range("num_envs", num_envs, 1)
        super().__init__(batch_size=torch.Size([num_envs]), device=torch.device(device))
        self.cfg, self.dtype = cfg, dtype
        b, n, lm, dev = num_envs, cfg.n_pairs, cfg.n_landmarks, self.device
        self.n_pairs, self.n_landmarks = n, lm
        self.steps_per_episode = cfg.steps_per_episode
        self.rng = torch.Generator()  # the env's one random stream, on CPU (seeded, checkpointed)
        f = dict(dtype=dtype, device=dev)
        long = dict(dtype=torch.long, device=dev)
        boolean = dict(dtype=torch.bool, device=dev)
        self.rover_dim, self.tower_dim = n + N_MESSAGES + 4, n + 4
        if cfg.groups == "classes":
            sizes = {"rovers": (n, self.rover_dim), "towers": (n, self.tower_dim)}
        else:
            sizes = {"agents": (2 * n, 2 + self.rover_dim + self.tower_dim)}
        obs, act, rew = {}, {}, {}
        for g, (k, d) in sizes.items():
            entries = dict(observation=Unbounded((b, k, d), **f), active=Categorical(2, shape=(b, k), **boolean),
                           valid=Categorical(2, shape=(b, k), **boolean))
            if cfg.info_mode == "graph":
                entries.update(node_features=Unbounded((b, k, k, d), **f),
                               node_type=Categorical(1, shape=(b, k, k), **long),
                               edge_mask=Binary(n=k, shape=(b, k, k), **boolean),
                               edge_dist=Unbounded((b, k, k), **f))
            obs[g] = Composite(**entries, shape=(b, k), device=dev)
            act[g] = Composite(action=Categorical(N_ACTIONS, shape=(b, k), **long), shape=(b, k), device=dev)
            rew[g] = Composite(reward=Unbounded((b, k, 1), **f), shape=(b, k), device=dev)
        self.observation_spec = Composite(**obs, episode_metrics=Unbounded((b, len(METRIC_NAMES)), **f),
                                          shape=(b,), device=dev)
        self.action_spec = Composite(**act, shape=(b,), device=dev)
        self.reward_spec = Composite(**rew, shape=(b,), device=dev)
        self.done_spec = Composite(done=Categorical(2, shape=(b, 1), **boolean),
                                   terminated=Categorical(2, shape=(b, 1), **boolean),
                                   truncated=Categorical(2, shape=(b, 1), **boolean), shape=(b,), device=dev)
        # World state, in a dict (assigning attributes of an nn.Module is slow); pairs are indexed by tower.
        self._s = {
            "t": torch.zeros(b, **long),
            "rover_pos": torch.zeros(b, n, 2, **f), "rover_vel": torch.zeros(b, n, 2, **f),
            "tower_pos": torch.zeros(b, n, 2, **f), "landmarks": torch.zeros(b, lm, 2, **f),
            "tower_rover": torch.arange(n, **long).expand(b, n).clone(),  # the rover of tower i
            "rover_tower": torch.arange(n, **long).expand(b, n).clone(),  # the tower of rover r
            "goal": torch.zeros(b, n, **long),  # the goal landmark of tower i's pair
            "message": torch.zeros(b, n, N_MESSAGES, **f),  # the last message each rover received
            # the schedule of the 2 n agents: rovers 0..n-1, then towers n..2n-1
            "mu": torch.ones(b, 2 * n, **long), "next_due": torch.zeros(b, 2 * n, **long),
            "rank": torch.arange(2 * n, **long).expand(b, 2 * n).clone(),
            "active": torch.ones(b, 2 * n, **boolean), "valid": torch.ones(b, 2 * n, **boolean),
            # per pair: reached (0/1), first arrival step, reward so far; per world: channels passed
            "reached": torch.zeros(b, n, **boolean), "arrival": torch.zeros(b, n, **f),
            "reward": torch.zeros(b, n, **f), "comm": torch.zeros(b, **f),
        }
        self._eye = torch.eye(N_MESSAGES, **f)
        self._eye_n = torch.eye(n, **f)
        self.accel_effective = cfg.accel * cfg.accel if cfg.accel_quirk else cfg.accel
        # learners: rewards at an agent's steps between two decisions belong to the earlier one
        self.rewards_between_decisions = cfg.mode == "async" and cfg.between_decisions == "accumulate"
        self.set_seed(0 if seed is None else seed)

    # ------------------------------------------------------------------ TorchRL API
    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(int(0 if seed is None else seed))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        s, cfg = self._s, self.cfg
        b, n, lm = self.batch_size[0], self.n_pairs, self.n_landmarks
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1)
            if bool(mask.all()):
                mask = None
        idx = torch.arange(b, device=self.device) if mask is None else mask.nonzero().squeeze(-1)
        m = idx.numel()
        if m > 0:
            rng, dev, dt, a = self.rng, self.device, self.dtype, cfg.arena

            def uniform(*shape):
                return ((torch.rand(*shape, generator=rng, dtype=torch.float64) * 2 - 1) * a).to(dev, dt)

            # MAAC reset_world: a random rover for each tower (np.random.shuffle), a goal landmark per
            # pair drawn independently (np.random.choice: two pairs may share one), then every agent
            # U[-1, 1]^2 at rest and the landmarks U[-1, 1]^2.
            perm = torch.rand(m, n, generator=rng).argsort(-1).to(dev)
            s["tower_rover"][idx] = perm
            s["rover_tower"][idx] = perm.argsort(-1)
            s["goal"][idx] = torch.randint(0, lm, (m, n), generator=rng).to(dev)
            s["rover_pos"][idx] = uniform(m, n, 2)
            s["tower_pos"][idx] = uniform(m, n, 2)
            s["landmarks"][idx] = uniform(m, lm, 2)
            s["rover_vel"][idx] = 0.0
            s["message"][idx] = 0.0  # MAAC: state.c = zeros at reset
            s["t"][idx] = 0
            s["reached"][idx] = False
            s["arrival"][idx] = 0.0
            s["reward"][idx] = 0.0
            s["comm"][idx] = 0.0
            if cfg.mode == "async":
                s["mu"][idx] = schedule.draw_intervals((m, 2 * n), cfg.mu_max, rng, dev)
                s["rank"][idx] = schedule.draw_priority((m, 2 * n), rng, dev)
                s["next_due"][idx] = 0
        self._schedule()
        out = self._observe()
        false = torch.zeros(b, 1, dtype=torch.bool, device=self.device)
        out.update({"episode_metrics": torch.zeros(b, len(METRIC_NAMES), dtype=self.dtype, device=self.device),
                    "done": false, "terminated": false.clone(), "truncated": false.clone()})
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s, cfg = self._s, self.cfg
        b, n = self.batch_size[0], self.n_pairs
        if cfg.groups == "classes":
            a_rover = _action_indices(tensordict.get(("rovers", "action")), b, n, "rovers")
            a_tower = _action_indices(tensordict.get(("towers", "action")), b, n, "towers")
        else:
            a_all = _action_indices(tensordict.get(("agents", "action")), b, 2 * n, "agents")
            a_rover, a_tower = a_all[:, :n], a_all[:, n:]
        active = s["active"].clone()  # the agents acting at this step t
        act_rover, act_tower = active[:, :n], active[:, n:]
        # an inactive rover applies no force (SPEC 7: a = null) and coasts
        a_rover = torch.where(act_rover, a_rover, 0)
        # MPE environment._set_action: u = [a1 - a2, a3 - a4] * accel (sensitivity); core.integrate_state:
        # v (1 - damping) + u / mass dt, speed clipped to max_speed, p + v dt (mass 1)
        u = torch.stack([(a_rover == 1).to(self.dtype) - (a_rover == 2).to(self.dtype),
                         (a_rover == 3).to(self.dtype) - (a_rover == 4).to(self.dtype)], -1)
        vel = s["rover_vel"] * (1.0 - cfg.damping) + u * (self.accel_effective * cfg.dt)
        speed = vel.norm(dim=-1, keepdim=True)
        vel = torch.where(speed > cfg.max_speed, vel / speed.clamp_min(1e-12) * cfg.max_speed, vel)
        s["rover_vel"].copy_(vel)
        s["rover_pos"].add_(vel * cfg.dt)
        # messages: tower i's message reaches rover tower_rover[i] when both act at t (always in sync
        # mode). SPEC 7 silent: what the rover sees when nothing passes: chosen its last received message
        # (MAAC's "state.c" holds the last message; no decay, no blanking)
        passed = act_tower & act_rover.gather(1, s["tower_rover"])  # per pair (tower index) [B, n]
        rt = s["rover_tower"]
        got = passed.gather(1, rt)  # per rover
        sent = self._eye[a_tower.gather(1, rt)]  # its tower's message, one-hot [B, n, 5]
        s["message"].copy_(torch.where(got.unsqueeze(-1), sent, s["message"]))
        # SPEC 7 silent: which steps f_comm counts: the T decision steps t = 0..T-1 (as env=async_satellite)
        s["comm"].add_(passed.sum(-1).to(self.dtype))
        t_acted = s["t"].unsqueeze(-1).clone()  # the step the agents acted at
        s["t"].add_(1)
        # rewards per pair, after the step (MAAC calc_rewards). SPEC 7 silent: when a rover has "reached":
        # within the threshold after a step (t = 1..T; the start is not counted), first arrival step t
        d2 = self._pair_dist2()
        within = d2 < cfg.goal_threshold_sq
        r_pair = -d2 + cfg.goal_bonus * within.to(self.dtype)
        s["reward"].add_(r_pair)
        first = within & ~s["reached"]
        s["arrival"].copy_(torch.where(first, s["t"].unsqueeze(-1).to(self.dtype), s["arrival"]))
        s["reached"].logical_or_(within)
        r_rover, r_tower = r_pair.gather(1, rt), r_pair
        if cfg.mode == "async":
            # SPEC 7: an agent stores its pair's reward at its own decision steps (dropped between
            # them unless between_decisions=accumulate: then every step, carried by the learner).
            # SPEC 7 silent: no agent finishes in Rover-Tower (``valid`` stays true: the +10 is earned
            # "while" at the goal, so a rover keeps acting there); S(t) is the pair, never the team
            if cfg.between_decisions == "drop":
                r_rover = torch.where(act_rover, r_rover, 0.0)
                r_tower = torch.where(act_tower, r_tower, 0.0)
            s["next_due"].copy_(schedule.next_due_after(t_acted, s["next_due"], active, s["mu"]))
            if cfg.mu_resample == "action":
                fresh = schedule.draw_intervals(active.shape, cfg.mu_max, self.rng, self.device)
                s["mu"].copy_(torch.where(active, fresh, s["mu"]))
        self._schedule()
        out = self._observe()
        if cfg.groups == "classes":
            out["rovers"].set("reward", r_rover.unsqueeze(-1))
            out["towers"].set("reward", r_tower.unsqueeze(-1))
        else:
            out["agents"].set("reward", torch.cat([r_rover, r_tower], 1).unsqueeze(-1))
        done = (s["t"] >= self.steps_per_episode).unsqueeze(-1)
        if bool(done.any()):
            metrics = torch.where(done, self._episode_metrics(within), 0.0)
        else:
            metrics = torch.zeros(b, len(METRIC_NAMES), dtype=self.dtype, device=self.device)
        out.update({"episode_metrics": metrics, "done": done, "terminated": torch.zeros_like(done),
                    "truncated": done.clone()})
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ rules
    def _schedule(self) -> None:
        """``active`` [B, 2n] at the current step: everyone in sync mode, SPEC 7's schedule in async."""
        s = self._s
        if self.cfg.mode == "sync":
            s["active"].fill_(True)
        else:
            s["active"].copy_(schedule.active_agents(s["t"].unsqueeze(-1), s["next_due"], s["valid"], s["rank"],
                                                     self.cfg.max_active))

    def _pair_goal(self) -> torch.Tensor:
        """Goal position of each pair (tower index) [B, n, 2]."""
        s = self._s
        return s["landmarks"].gather(1, s["goal"].unsqueeze(-1).expand(-1, -1, 2))

    def _pair_rover_pos(self) -> torch.Tensor:
        s = self._s
        return s["rover_pos"].gather(1, s["tower_rover"].unsqueeze(-1).expand(-1, -1, 2))

    def _pair_dist2(self) -> torch.Tensor:
        """|rover - goal|^2 per pair (tower index) [B, n]."""
        return (self._pair_rover_pos() - self._pair_goal()).square().sum(-1)

    def _observe(self) -> dict:
        s, b, n = self._s, self.batch_size[0], self.n_pairs
        rover_obs = torch.cat([self._eye_n[s["rover_tower"]], s["message"], s["rover_pos"], s["rover_vel"]], -1)
        # MAAC speaker observation (envs/mpe_scenarios/multi_speaker_listener.py): listener index one-hot,
        # listener position, goal landmark position. SPEC 7 silent: absolute or relative positions:
        # chosen MAAC's absolute ones (the rover's too)
        tower_obs = torch.cat([self._eye_n[s["tower_rover"]], self._pair_rover_pos(), self._pair_goal()], -1)
        active, valid = s["active"], s["valid"]
        if self.cfg.groups == "classes":
            out = {}
            for g, ob, sl in (("rovers", rover_obs, slice(0, n)), ("towers", tower_obs, slice(n, 2 * n))):
                out[g] = TensorDict._new_unsafe({"observation": ob, "active": active[:, sl].clone(),
                                                 "valid": valid[:, sl].clone()},
                                                batch_size=torch.Size([b, n]), device=self.device)
            return out
        ones, zeros = rover_obs.new_ones(b, n, 1), rover_obs.new_zeros(b, n, 1)
        obs = torch.cat([torch.cat([ones, zeros, rover_obs, rover_obs.new_zeros(b, n, self.tower_dim)], -1),
                         torch.cat([zeros, ones, tower_obs.new_zeros(b, n, self.rover_dim), tower_obs], -1)], 1)
        entries = {"observation": obs, "active": active.clone(), "valid": valid.clone()}
        if self.cfg.info_mode == "graph":
            k = 2 * n
            entries["node_features"] = obs.unsqueeze(1).expand(b, k, k, obs.shape[-1]).clone()
            entries["node_type"] = torch.zeros(b, k, k, dtype=torch.long, device=self.device)
            entries["edge_mask"] = self._partners() & active.unsqueeze(-1) & active.unsqueeze(-2)
            entries["edge_dist"] = obs.new_zeros(b, k, k)
        return {"agents": TensorDict._new_unsafe(entries, batch_size=torch.Size([b, 2 * n]), device=self.device)}

    def _partners(self) -> torch.Tensor:
        """[B, 2n, 2n] bool, entry (k, j): agent j is agent k's partner (rovers 0..n-1, towers n..2n-1)."""
        s, b, n = self._s, self.batch_size[0], self.n_pairs
        partner = torch.cat([n + s["rover_tower"], s["tower_rover"]], 1)  # [B, 2n]
        return torch.nn.functional.one_hot(partner, 2 * n).to(torch.bool)

    def _episode_metrics(self, within_now: torch.Tensor) -> torch.Tensor:
        s, steps, n = self._s, self.steps_per_episode, self.n_pairs
        reached = s["reached"]
        frac = torch.where(reached, s["arrival"], torch.full_like(s["arrival"], steps)) / steps
        team = s["reward"].sum(-1)
        out = [reached.all(-1).to(self.dtype), within_now.all(-1).to(self.dtype), frac.mean(-1), team,
               team / n,  # each pair's two members receive the pair's reward: per agent = per pair
               s["comm"] / (n * steps)]
        return torch.stack(out, -1)

    # ------------------------------------------------------------------ user helpers
    @property
    def group_map(self) -> dict[str, list[str]]:
        rovers = [f"rover_{i}" for i in range(self.n_pairs)]
        towers = [f"tower_{i}" for i in range(self.n_pairs)]
        return {"rovers": rovers, "towers": towers} if self.cfg.groups == "classes" else {"agents": rovers + towers}

    @property
    def state(self) -> dict[str, torch.Tensor]:
        """The world state tensors (read-only view: use :meth:`set_state` to change them)."""
        return {k: v.clone() for k, v in self._s.items()}

    @property
    def intervals(self) -> torch.Tensor:
        """Each agent's interval mu [B, 2n] (rovers, then towers); writable in place (hand-built scenes)."""
        return self._s["mu"]

    @property
    def t(self) -> torch.Tensor:
        return self._s["t"]

    def pair_goal(self) -> torch.Tensor:
        """Goal position of each pair (tower index) [B, n, 2]."""
        return self._pair_goal()

    def set_state(self, **kwargs: torch.Tensor) -> TensorDictBase:
        """Overwrite parts of the world (hand-built scenes): any of ``rover_pos``, ``rover_vel``,
        ``tower_pos``, ``landmarks``, ``tower_rover`` (the rover of each tower), ``goal`` (each pair's
        landmark), ``message``, ``mu``, ``next_due``; returns the fresh observations."""
        s = self._s
        allowed = ("rover_pos", "rover_vel", "tower_pos", "landmarks", "tower_rover", "goal", "message", "mu",
                   "next_due")
        for k, v in kwargs.items():
            if k not in allowed:
                raise ValueError(f"set_state({k}=...) is not valid; choose from: {', '.join(allowed)}")
            s[k].copy_(torch.as_tensor(v, dtype=s[k].dtype).to(self.device).expand_as(s[k]))
        if "tower_rover" in kwargs:
            s["rover_tower"].copy_(s["tower_rover"].argsort(-1))
        self._schedule()
        out = self._observe()
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    def get_rng_state(self) -> torch.Tensor:
        """State of the env's one random stream (resets, intervals), for checkpoints."""
        return self.rng.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self.rng.set_state(state)

    def __repr__(self) -> str:
        c = self.cfg
        return (f"RoverTowerEnv(mode={c.mode}, n_pairs={c.n_pairs}, n_landmarks={c.n_landmarks}, "
                f"num_envs={self.batch_size[0]}, steps={self.steps_per_episode}, accel_quirk={c.accel_quirk})")
