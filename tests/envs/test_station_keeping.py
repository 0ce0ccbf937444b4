"""Station keeping (spacemarl/envs/tasks/station_keeping.py): hand-built scenes with known answers,
and its reset distribution. Slots on the along-track axis (x = 0) at rest are equilibria of the
Clohessy-Wiltshire equations, so agents and debris placed there at rest stay put (to rounding)."""
import math

import pytest
import torch

from spacemarl.envs import make_env
from spacemarl.errors import ConfigError

from .helpers import run_episode, step

F64 = torch.float64
BACKENDS = ("numba", "torch")
SLOTS = [[[0.0, -0.3], [0.0, 0.3]]]  # km
REST = torch.zeros(1, 2, 2)


def _scene(backend, agent_pos, episode_length=10, n_obstacles=0, **kw):
    env = make_env("cw", "station_keeping", n_agents=2, n_obstacles=n_obstacles, num_envs=1, dtype=F64,
                   episode_length=episode_length, backend=backend, **kw)
    env.reset()
    env.set_physical_state(agent_pos=agent_pos, agent_vel=REST, landmark_pos=SLOTS)
    return env


@pytest.mark.parametrize("backend", BACKENDS)
def test_holding_the_slot_to_the_end_succeeds_at_zero_cost(backend):
    env = _scene(backend, SLOTS, episode_length=50)
    outs, m = run_episode(env, lambda k: [[0, 0]])
    assert float(m["success_rate"]) == 1.0 and float(m["success_end_rate"]) == 1.0
    assert math.isclose(float(m["episode_fraction"]), 1 / 50)  # at the slot from the first step
    assert max(float(o["next", "agents", "reward"].abs().max()) for o in outs) < 1e-12  # -d = 0, no burn


@pytest.mark.parametrize("backend", BACKENDS)
def test_leaving_in_the_last_20_percent_fails_though_the_slot_was_reached(backend):
    """10 steps: the last 20 % are steps 9 and 10. Two burns along-track at steps 8 and 9 carry the
    agent 25 m + 75 m off its slot by step 9: success 0, although it sat on its slot from step 1 (what
    SPEC 6's "ever reached" rule of the other tasks would count as a success)."""
    env = _scene(backend, SLOTS)
    _, m = run_episode(env, lambda k: [[3 if k in (7, 8) else 0, 0]])
    off = float((env.physical_state()["agent_pos"][0, 0] - torch.tensor(SLOTS[0][0], dtype=F64)).norm())
    assert off > 0.1
    assert float(m["success_rate"]) == 0.0 and float(m["success_end_rate"]) == 0.0
    assert math.isclose(float(m["episode_fraction"]), (1 / 10 + 1 / 10) / 2)  # both arrived at step 1


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("arrive_after,success", [(8, 1.0), (9, 0.0)])
def test_success_needs_the_slot_at_each_of_the_last_20_percent_of_steps(backend, arrive_after, success):
    """Agent 0 waits 0.15 km off its slot (at rest on the axis: it stays) and is put on its slot after
    step ``arrive_after`` of 10: inside from step 9 on is a success, from step 10 on is not. Its reward
    is -0.15 per step while away and 0 after (individual rewards: -d to its own slot)."""
    env = _scene(backend, [[[0.0, -0.45], [0.0, 0.3]]], reward_sharing="individual")
    outs = []
    for k in range(1, 11):
        outs.append(step(env, [[0, 0]]))
        if k == arrive_after:
            env.set_physical_state(agent_pos=SLOTS)
    rewards = [float(o["next", "agents", "reward"][0, 0, 0]) for o in outs]
    assert rewards[:arrive_after] == pytest.approx([-0.15] * arrive_after, abs=1e-12)
    assert rewards[arrive_after:] == pytest.approx([0.0] * (10 - arrive_after), abs=1e-12)
    assert bool(outs[-1]["next", "done"].all())
    metrics = dict(zip(env.metric_names, outs[-1]["next", "episode_metrics"][0].tolist()))
    assert metrics["success_rate"] == success and metrics["success_end_rate"] == 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_reward_is_the_distance_to_the_own_slot_not_the_nearest(backend):
    """Agents on each other's slots: 0.6 km from their own (slots are matched fixed, no Hungarian)."""
    env = _scene(backend, [[[0.0, 0.3], [0.0, -0.3]]], reward_sharing="individual")
    td = step(env, [[0, 0]])
    torch.testing.assert_close(td["next", "agents", "reward"][0, :, 0], torch.full((2,), -0.6, dtype=F64),
                               rtol=0, atol=1e-12)
    torch.testing.assert_close(env.goal_pos[0], torch.tensor(SLOTS[0], dtype=F64), rtol=0, atol=0)
    torch.testing.assert_close(td["next", "agents", "observation"][0, :, 4:],
                               torch.tensor([[0.0, -0.6], [0.0, 0.6]], dtype=F64), rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_collision_and_fuel_terms(backend):
    """Debris at rest 50 m from agent 0 on its slot: -5 per step. Agent 1 burns once at fuel_per_burn
    0.25: its reward is -d(1, slot_1) - 0.25 (d measured from the state)."""
    env = _scene(backend, SLOTS, n_obstacles=1, reward_sharing="individual", fuel_per_burn=0.25)
    env.set_physical_state(obstacle_pos=[[[0.0, -0.25]]], obstacle_vel=torch.zeros(1, 1, 2))
    r = step(env, [[0, 1]])["next", "agents", "reward"][0, :, 0]
    d1 = float((env.physical_state()["agent_pos"][0, 1] - torch.tensor(SLOTS[0][1], dtype=F64)).norm())
    assert 0.02 < d1 < 0.03  # one burn: about 25 m
    torch.testing.assert_close(r, torch.tensor([-5.0, -d1 - 0.25], dtype=F64), rtol=0, atol=1e-12)
    torch.testing.assert_close(env.physical_state()["obstacle_pos"][0, 0], torch.tensor([0.0, -0.25], dtype=F64),
                               rtol=0, atol=1e-12)  # debris at rest on the axis stays put


@pytest.mark.parametrize("dynamics", ["cw", "cw_j2"])
def test_resets_start_near_the_own_slot_and_debris_crosses_a_slot(dynamics):
    """Agents within 0.2 km of their slots with velocity errors up to 1 m/s; slots 0.6 km apart
    along-track; debris starts at least agent_separation from every agent and, coasting, passes
    exactly through a slot at a step in 15..30 of 50 (even with env.obstacle_motion=fixed)."""
    b = 4000
    env = make_env(dynamics, "station_keeping", n_agents=3, n_obstacles=2, num_envs=b, seed=3, dtype=F64)
    assert env.cfg.obstacle_motion == "fixed" and env.steps_per_episode == 50
    env.reset()
    ps = env.physical_state()
    slots, agents = ps["landmark_pos"], ps["agent_pos"]
    off = (agents - slots).norm(dim=-1)
    assert float(off.max()) <= 0.2 and float(off.max()) > 0.19
    speed = ps["agent_vel"].norm(dim=-1) * 1e3  # m/s (slots at rest)
    assert float(speed.max()) <= 1.0 and float(speed.max()) > 0.99 and torch.all(ps["goal_pos"] == slots)
    torch.testing.assert_close(slots[:, 1:, 1] - slots[:, :-1, 1], torch.full((b, 2), 0.6, dtype=F64))
    assert float((slots[:, :, 0] - slots[:, :1, 0]).abs().max()) == 0.0 and float(slots[:, 1, :].abs().max()) <= 0.2
    assert float(torch.cdist(ps["obstacle_pos"], agents).min()) >= 0.2
    closest = torch.full((b, 2), math.inf, dtype=F64)
    at = torch.zeros(b, 2, dtype=torch.long)
    for k in range(1, 51):
        step(env, torch.zeros(b, 3))
        d = torch.cdist(env.physical_state()["obstacle_pos"], slots).amin(-1)
        at = torch.where(d < closest, k, at)
        closest = torch.minimum(closest, d)
    assert float(closest.max()) < 1e-9
    assert int(at.min()) == 15 and int(at.max()) == 30


def test_station_keeping_needs_orbital_dynamics():
    with pytest.raises(ConfigError, match="env.dynamics='ground' is not valid for env.task='station_keeping'; "
                                          "choose one of: cw, cw_j2"):
        make_env("ground", "station_keeping", num_envs=2)


@pytest.mark.parametrize("variant", [
    dict(goal_motion="natural", fuel_per_burn=0.2, reward_sharing="individual"),
    dict(dynamics="cw_j2", n_agents=5, n_obstacles=3, noise_sigma=[0.02], info_mode="global"),
])
def test_backends_agree_on_station_keeping_variants(variant):
    from .test_backends import _run_episodes
    kw = dict(dynamics="cw", task="station_keeping", info_mode="graph", n_agents=3, n_obstacles=1) | variant
    fused, ref, steps, flips = _run_episodes(**kw)
    assert steps == 2 * 50
    torch.testing.assert_close(fused, ref, rtol=1e-10, atol=1e-12)
    assert sum(flips.values()) == 0, f"flipped decisions: {flips}"
