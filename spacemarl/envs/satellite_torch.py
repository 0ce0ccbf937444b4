"""The satellite env's reference step: plain torch ops on batch-last views ([N, ..., B]), on any device.

:class:`TorchStep` is a mixin of :class:`spacemarl.envs.satellite_env.SatelliteEnv` (``backend=torch``,
and every non-CPU device or half precision): the dynamics with the MPE contact force, the observations
of each info mode, and the per-agent episode accumulators. The fused numba kernels
(:mod:`spacemarl.envs.fused`) compute the same and are tested against it (tests/envs/test_backends.py).
"""
from __future__ import annotations

import torch

from spacemarl.envs import metrics as M
from spacemarl.envs.tasks import Step


def _batch_first(x_t: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """[..., B] batch-last tensor -> contiguous batch-first tensor of ``shape`` (one 2-D transpose)."""
    return x_t.reshape(-1, shape[0]).T.contiguous().view(shape)


class TorchStep:
    """The torch step of :class:`~spacemarl.envs.satellite_env.SatelliteEnv` (its attributes, batch-last)."""

    def _step_torch(self, action: torch.Tensor) -> tuple[dict, torch.Tensor, torch.Tensor]:
        """One step with plain torch ops on batch-last views (the reference implementation)."""
        n = self.n_agents
        st = self.state_t
        old_pos_t = st[:n, :2].clone()
        inc_t = self._burn_table[action].permute(1, 2, 0)  # [N, 4, B]
        if self.contact_force > 0:
            inc_t = inc_t + torch.matmul(self._gamma, self._contact_accel_t())
        st[:n] = torch.matmul(self._phi, st[:n]).add_(inc_t)
        if self._passive is not None:
            st[self._passive] = torch.matmul(self._phi, st[self._passive])
        self.t.add_(1)  # in place: assigning attributes of an nn.Module is slow
        agents, goal_dist = self._observe()
        contact_t = (self.dist_t < self.collision_dist) & self._collide_mask
        n_coll = contact_t.sum(1).T.to(self.dtype)
        at_goal, first = self._accumulate(action, old_pos_t, goal_dist, contact_t, n_coll)
        reward = self._score(Step(goal_dist, at_goal, first, n_coll, action, self.t))
        return agents, reward, at_goal

    def _contact_accel_t(self) -> torch.Tensor:
        """MPE soft contact force on each agent from agents and obstacles, [N, 2, B] (mass 1).

        Computed from the current state (which the user may have written since the last observation).
        """
        k = self.cfg.contact_margin
        rel_t, d = self._pairwise_t()
        d = d.clamp_min(1e-9)
        pen = torch.nn.functional.softplus(-(d - self.collision_dist) / k) * k
        mag = torch.where(self._collide_mask, self.contact_force * pen / d, 0.0)
        return -(mag.unsqueeze(2) * rel_t).sum(1)

    def _pairwise_t(self) -> tuple[torch.Tensor, torch.Tensor]:
        """True position of every entity relative to each agent [N, E, 2, B] and its distance [N, E, B]."""
        pos_t = self.state_t[:, :2]
        rel_t = pos_t.unsqueeze(0) - pos_t[:self.n_agents].unsqueeze(1)
        return rel_t, (rel_t[:, :, 0] * rel_t[:, :, 0] + rel_t[:, :, 1] * rel_t[:, :, 1]).sqrt_()

    def _observe_torch(self) -> tuple[dict, torch.Tensor]:
        """``_observe`` with plain torch ops on batch-last views."""
        n, e, b, st = self.n_agents, self.n_entities, self.batch_size[0], self.state_t
        pos_t = st[:, :2]
        goal_t = self._update_goals().permute(1, 2, 0)
        rel_t, self.dist_t = self._pairwise_t()
        gd = goal_t - pos_t[:n]
        goal_dist = (gd[:, 0] * gd[:, 0] + gd[:, 1] * gd[:, 1]).sqrt_().T
        own_t = st[:n]
        eps = self._noise()
        if eps is not None:  # each agent's own state is observed with noise (SPEC 4)
            own_t = own_t + eps.permute(1, 2, 0) * self._noise_sigma
        own_pos_t, own_vel_t = own_t[:, :2], own_t[:, 2:]
        parts = [own_vel_t, own_pos_t, goal_t - own_pos_t]
        agents: dict = {}
        mode = self.cfg.info_mode
        if mode == "global":
            rel_obs = rel_t if self._noise_sigma is None else pos_t.unsqueeze(0) - own_pos_t.unsqueeze(1)
            others = rel_obs[torch.arange(n, device=self.device).unsqueeze(-1), self._others_flat]
            parts.append(others.reshape(n, 2 * (e - 1), b))
        elif mode == "graph":
            src_t = torch.cat([st, torch.cat([goal_t, pos_t[n:]], 0)], 1)  # [E, 6, B]
            ref_t = torch.cat([own_pos_t, own_vel_t, own_pos_t], 1)  # [N, 6, B]
            feat_t = src_t.unsqueeze(0) - ref_t.unsqueeze(1)  # [N, E, 6, B]
            if not self.cfg.goal_sharing:
                feat_t[:, :, 4:] *= self._goal_keep
            self.edge_t = (self.dist_t > 0) & (self.dist_t < self.rho)
            agents["node_features"] = _batch_first(feat_t, (b, n, e, feat_t.shape[2]))
            agents["node_type"] = self._node_type
            agents["edge_mask"] = _batch_first(self.edge_t, (b, n, e))
            agents["edge_dist"] = _batch_first(self.dist_t, (b, n, e))
        obs_t = torch.cat(parts, 1)
        agents["observation"] = _batch_first(obs_t, (b, n, obs_t.shape[1]))
        return agents, goal_dist

    def _accumulate(self, action: torch.Tensor, old_pos_t: torch.Tensor, goal_dist: torch.Tensor,
                    contact_t: torch.Tensor, n_coll: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Add this step's geometry and arrivals to the per-agent episode accumulators (one fused add);
        returns at_goal and first (at the goal for the first time this episode), [B, N] bool."""
        dt, n, acc = self.dtype, self.n_agents, self.acc
        at_goal = goal_dist < self.goal_radius
        first = at_goal & (acc[..., M.REACHED] == 0)
        t = self.t.unsqueeze(-1).to(dt)
        new_contacts = (contact_t & ~self._prev_contact.permute(1, 2, 0)).sum(1).T.to(dt)
        self._prev_contact.copy_(contact_t.permute(2, 0, 1))
        moved = self.state_t[:n, :2] - old_pos_t
        step_len = (moved[:, 0] * moved[:, 0] + moved[:, 1] * moved[:, 1]).sqrt_().T
        edge_t = self.edge_t if self.cfg.info_mode == "graph" else (self.dist_t > 0) & (self.dist_t < self.rho)
        channels = [None] * M.N_ADDITIVE_BACKEND_CHANNELS
        channels[M.COLL_STEPS], channels[M.COLL_EVENTS] = n_coll, new_contacts
        channels[M.BURNS], channels[M.DISTANCE] = (action > 0).to(dt), step_len
        channels[M.CONNECTED] = edge_t.any(1).T.to(dt)
        channels[M.REACHED] = first.to(dt)
        channels[M.FIRST_ARRIVAL] = channels[M.REACHED] * t
        self._acc[:M.N_ADDITIVE_BACKEND_CHANNELS].add_(torch.stack(channels))
        away = acc[..., M.LAST_AWAY]
        away.copy_(torch.where(at_goal, away, t))
        self.comm_edges.add_((edge_t & self._agent_agent).sum((0, 1)).to(dt))
        return at_goal, first
