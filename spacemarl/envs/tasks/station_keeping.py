"""Station keeping: every agent holds its own slot to the end of the episode while debris crosses.

* Slots (the landmarks, one per agent, matched fixed: slot i is agent i's goal): an along-track
  train, slot i at c + (0, (i - (N - 1) / 2) s) with spacing s = 2 START_RADIUS_KM +
  env.agent_separation_km (0.6 km by default, so agents start at least agent_separation apart) and
  centre c ~ U(-TRAIN_CENTRE_KM, TRAIN_CENTRE_KM)^2 per world. Slots are fixed in the Hill frame
  (with env.goal_motion=natural they coast on drift-free orbits instead).
* Agents start uniformly in the START_RADIUS_KM (0.2 km) disc around their own slot, with the
  slot's velocity plus an error of uniform direction and magnitude U(0, VELOCITY_ERROR_MPS): up to
  1 m/s, 0.6 of one burn's 1.67 m/s, enough to leave the 50 m goal radius within a few steps.
* Obstacles are crossing debris. Each passes exactly through a random slot at a random step
  k ~ U{CROSSING_WINDOW[0] T .. CROSSING_WINDOW[1] T} (rounded; 15..30 of 50), at CROSSING_SPEED_MPS
  (1.5 m/s) on a heading within 45 deg of the radial axis (either way): its start state is that
  crossing state propagated back k steps by the inverse of the env's own state-transition matrix,
  so it follows a free relative orbit exactly; a world whose debris would start within
  env.agent_separation_km of an agent draws its crossings again. The obstacles always coast
  (``obstacle_motion`` pins env.obstacle_motion to natural), hence orbital dynamics only: on the
  ground nothing coasts.
* 50 steps (25 min); the last 20 % are the last ceil(T / 5) = 10 steps.
* Reward per agent and step: -d(i, slot_i) [L], -env.collision_penalty per contact,
  -env.fuel_per_burn per burn (SPEC 6's fuel price: the cost of holding a slot by burning).
* Success: every agent within the goal radius of its own slot at each of the last ceil(T / 5)
  steps; the agents' arrival steps (episode_fraction) count as for the other tasks.
"""
from __future__ import annotations

import math

import torch

from spacemarl.envs.sampling import placement_dtype
from spacemarl.envs.tasks.base import Episode, Step, Task
from spacemarl.errors import ConfigError

START_RADIUS_KM = 0.2
TRAIN_CENTRE_KM = 0.2
VELOCITY_ERROR_MPS = 1.0
CROSSING_SPEED_MPS = 1.5
CROSSING_WINDOW = (0.3, 0.6)  # crossing steps, as fractions of the episode
HEADING_SPREAD_DEG = 45.0  # around the radial axis
HOLD_DIVISOR = 5  # success: inside for the last ceil(T / 5) steps (20 %)
MAX_DRAWS = 100


def _unit(angle: torch.Tensor) -> torch.Tensor:
    return torch.stack([angle.cos(), angle.sin()], -1)


class StationKeeping(Task):
    name = "station_keeping"
    episode_length = 50
    team = {"n_agents": 3, "n_obstacles": 1}
    dynamics = ("cw", "cw_j2")
    obstacle_motion = "natural"

    @classmethod
    def n_landmarks(cls, n_agents: int) -> int:
        return n_agents  # slot i is agent i's goal

    def __init__(self, env) -> None:
        super().__init__(env)
        steps = env.steps_per_episode
        lo = max(1, int(CROSSING_WINDOW[0] * steps + 0.5))
        self.crossing_steps = (lo, max(lo, int(CROSSING_WINDOW[1] * steps + 0.5)))
        # Phi^k and Phi^-k (float64): where a coasting state is k steps later, and was k steps before
        phi = env.linear.phi.to(torch.float64)
        ahead, back = [torch.eye(4, dtype=torch.float64)], [torch.eye(4, dtype=torch.float64)]
        for _ in range(self.crossing_steps[1]):
            ahead.append(phi @ ahead[-1])
            back.append(torch.linalg.solve(phi, back[-1]))
        self.ahead, self.back = torch.stack(ahead), torch.stack(back)
        self.km_to_core, self.mps_to_core = 1.0 / self.length_km, 1e-3 * env.units.time_s / self.length_km

    def check_feasible(self, env) -> None:
        """The slots are laid out, not drawn: always placeable."""

    def targets(self, landmarks: torch.Tensor) -> torch.Tensor:
        return landmarks

    def reward(self, s: Step) -> torch.Tensor:
        return self.with_costs(self.distance_term(s), s)

    def success(self, e: Episode) -> torch.Tensor:
        hold = -(-e.steps // HOLD_DIVISOR)
        return (e.last_away <= e.steps - hold).all(-1)

    def reset(self, env, m: int) -> torch.Tensor:
        n, k, rng, work = env.n_agents, env.n_obstacles, env.rng, placement_dtype(self.dtype)
        spacing = (2.0 * START_RADIUS_KM + self.cfg.agent_separation_km) * self.km_to_core
        centre = (2.0 * torch.rand(m, 1, 2, generator=rng, dtype=work) - 1.0) * TRAIN_CENTRE_KM * self.km_to_core
        along = (torch.arange(n, dtype=work) - 0.5 * (n - 1)) * spacing
        slots = centre + torch.stack([torch.zeros_like(along), along], -1)  # [m, N, 2]
        u = torch.rand(m, n, 4, generator=rng, dtype=work)
        offset = START_RADIUS_KM * self.km_to_core * u[..., :1].sqrt() * _unit(2.0 * math.pi * u[..., 1])
        error = VELOCITY_ERROR_MPS * self.mps_to_core * u[..., 2:3] * _unit(2.0 * math.pi * u[..., 3])
        state = env.coasting_states(torch.cat([slots + offset, slots, torch.zeros(m, k, 2, dtype=work)], 1))
        state[:, :n, 2:] = state[:, n:2 * n, 2:] + error  # the slot's velocity plus the error
        if k == 0:
            return state
        obstacles, todo = state[:, 2 * n:], torch.arange(m)  # a view: filling it fills state
        sep = self.cfg.agent_separation_km * self.km_to_core
        for _ in range(MAX_DRAWS):  # redraw the worlds whose debris would start too close to an agent
            obstacles[todo] = self._crossing_starts(state[todo, n:2 * n], k, rng)
            todo = todo[torch.cdist(obstacles[todo, :, :2], state[todo, :n, :2]).flatten(1).amin(1) < sep]
            if todo.numel() == 0:
                return state
        raise ConfigError(f"env.agent_separation_km={self.cfg.agent_separation_km}: no crossing in {MAX_DRAWS} draws "
                          "starts that far from the agents; valid: a smaller separation")

    def _crossing_starts(self, slots: torch.Tensor, k: int, rng: torch.Generator) -> torch.Tensor:
        """[m, k, 4] start states of k obstacles per world, each crossing a random slot (whose states
        are ``slots`` [m, N, 4]) at a random step."""
        m, n, work = slots.shape[0], slots.shape[1], slots.dtype
        (lo, hi), u = self.crossing_steps, torch.rand(m, k, 4, generator=rng, dtype=work)
        slot = (u[..., 0] * n).long().clamp(max=n - 1)
        when = lo + (u[..., 1] * (hi - lo + 1)).long().clamp(max=hi - lo)
        heading = (2.0 * u[..., 2] - 1.0) * math.radians(HEADING_SPREAD_DEG) + math.pi * (u[..., 3] < 0.5)
        slot_state = slots.gather(1, slot.unsqueeze(-1).expand(-1, -1, 4)).to(torch.float64).unsqueeze(-1)
        if self.cfg.goal_motion == "natural":  # the slot coasts: cross where it is at that step
            slot_state = self.ahead[when] @ slot_state
        velocity = CROSSING_SPEED_MPS * self.mps_to_core * _unit(heading).to(torch.float64)
        crossing = torch.cat([slot_state[..., :2, 0], velocity], -1).unsqueeze(-1)
        return (self.back[when] @ crossing).squeeze(-1).to(work)


TASK = StationKeeping
