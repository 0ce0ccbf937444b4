"""Hand-built scenes with known answers: collisions, arrival, matching, rewards, delta-v, burns,
distance, fuel price."""
import math

import pytest
import torch

from spacemarl.envs import make_env
from spacemarl.envs.units import MU_EARTH_KM3_S2, R_EARTH_KM, schweighart_sedwick_c

from .helpers import run_episode, step

F64 = torch.float64
FAR = [[[0.0, 0.0]]]
BACKENDS = ("numba", "torch")


def test_two_agents_in_contact_count_one_collision_each():
    env = make_env("cw", n_agents=3, n_obstacles=0, num_envs=1, dtype=F64, episode_length=1)
    env.reset()
    env.set_physical_state(agent_pos=[[[0.0, 0.0], [0.06, 0.0], [0.9, 0.9]]], agent_vel=torch.zeros(1, 3, 2),
                           landmark_pos=[[[0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]]])
    _, m = run_episode(env, lambda k: [[0, 0, 0]])
    assert math.isclose(float(m["collisions_per_agent"]), 2 / 3)  # 1 + 1 + 0 over 3 agents
    assert math.isclose(float(m["collision_events_per_agent"]), 2 / 3)
    assert float(m["collision_episode_rate"]) == 1.0


def test_contact_over_several_steps_counts_each_step_but_one_event():
    env = make_env("cw", n_agents=1, n_obstacles=1, num_envs=1, dtype=F64, episode_length=4)
    env.reset()
    env.set_physical_state(agent_pos=[[[0.2, 0.2]]], agent_vel=torch.zeros(1, 1, 2), obstacle_pos=[[[0.2, 0.25]]],
                           landmark_pos=[[[-0.5, -0.5]]])
    outs, m = run_episode(env, lambda k: [[0]])
    assert float(m["collisions_per_agent"]) == 4.0
    assert float(m["collision_events_per_agent"]) == 1.0
    # reward: -distance to goal - 5 per collision
    d = math.dist((0.2, 0.2), (-0.5, -0.5))
    assert abs(float(outs[0]["next", "agents", "reward"]) - (-d - 5.0)) < 1e-3


def test_goal_reached_first_arrival_and_success():
    env = make_env("cw", n_agents=2, n_obstacles=0, num_envs=1, dtype=F64, episode_length=10)
    env.reset()
    env.set_physical_state(agent_pos=[[[0.0, 0.0], [0.5, 0.5]]], agent_vel=torch.zeros(1, 2, 2),
                           landmark_pos=[[[0.0, 0.0], [-0.5, -0.5]]])
    outs, m = run_episode(env, lambda k: [[0, 0]])
    # agent 0 sits on its goal from step 1 (drift over 30 s is far below 50 m); agent 1 never arrives
    assert float(m["success_rate"]) == 0.0
    assert math.isclose(float(m["episode_fraction"]), (1 / 10 + 1.0) / 2)
    r0 = float(outs[0]["next", "agents", "reward"][0, 0])
    assert math.isclose(r0, 5.0 - math.dist((0.5, 0.5), (-0.5, -0.5)), rel_tol=1e-3)  # team reward


def test_all_at_goal_gives_success_and_success_end():
    env = make_env("ground", n_agents=2, n_obstacles=0, num_envs=1, dtype=F64, episode_length=3)
    env.reset()
    goals = [[[0.3, 0.0], [-0.3, 0.0]]]
    env.set_physical_state(agent_pos=goals, agent_vel=torch.zeros(1, 2, 2), landmark_pos=goals)
    _, m = run_episode(env, lambda k: [[0, 0]])
    assert float(m["success_rate"]) == 1.0 and float(m["success_end_rate"]) == 1.0
    assert math.isclose(float(m["episode_fraction"]), 1 / 3)
    assert math.isclose(float(m["reward"]), 2 * 3 * 5.0)


def test_cluster_hungarian_matching_assigns_nearest_vertices():
    env = make_env("ground", "cluster", n_agents=4, n_obstacles=0, num_envs=1, dtype=F64)
    env.reset()
    c = torch.tensor([0.1, -0.2], dtype=F64)
    ang = torch.arange(4, dtype=F64) * math.pi / 2
    verts = c + 0.5 * torch.stack([ang.cos(), ang.sin()], -1)
    perm = torch.tensor([2, 0, 3, 1])
    td = env.set_physical_state(agent_pos=verts[perm].unsqueeze(0), agent_vel=torch.zeros(1, 4, 2),
                                landmark_pos=c.view(1, 1, 2))
    assert torch.allclose(env.physical_state()["goal_pos"][0], verts[perm])
    assert torch.allclose(td["agents", "observation"][0, :, 4:], torch.zeros(4, 2, dtype=F64), atol=1e-12)


def test_trailing_targets_are_equally_spaced_and_matched():
    env = make_env("cw", "trailing", n_agents=3, n_obstacles=0, num_envs=1, dtype=F64)
    env.reset()
    a, b = torch.tensor([-0.6, 0.0], dtype=F64), torch.tensor([0.6, 0.3], dtype=F64)
    pts = torch.stack([a, (a + b) / 2, b])
    agents = pts[[1, 2, 0]] + torch.tensor([0.0, 0.01], dtype=F64)
    env.set_physical_state(agent_pos=agents.unsqueeze(0), agent_vel=torch.zeros(1, 3, 2),
                           landmark_pos=torch.stack([a, b]).unsqueeze(0))
    assert torch.allclose(env.physical_state()["goal_pos"][0], pts[[1, 2, 0]])
    out = step(env, [[0, 0, 0]])
    d = (env.physical_state()["agent_pos"][0] - pts[[1, 2, 0]]).norm(dim=-1).mean()
    assert abs(float(out["next", "agents", "reward"][0, 0]) - 3 * -float(d)) < 1e-9  # team sum of -mean dist


def test_delta_v_and_distance_in_metres():
    env = make_env("cw", n_agents=1, n_obstacles=0, num_envs=1, dtype=F64, episode_length=6)
    env.reset()
    env.set_physical_state(agent_pos=[[[0.0, 0.0]]], agent_vel=torch.zeros(1, 1, 2), landmark_pos=[[[0.7, 0.7]]])
    path = [env.physical_state()["agent_pos"][0, 0].clone()]
    burns = [1, 1, 0, 3, 0, 2]
    outs = []
    for a in burns:
        outs.append(step(env, [[a]]))
        path.append(env.physical_state()["agent_pos"][0, 0].clone())
    m = outs[-1]["next", "episode_metrics"][0]
    names = env.metric_names
    dv = float(m[names.index("delta_v_per_agent_mps")])
    assert math.isclose(dv, 4 * 1.0 / 18.0 * 30.0, rel_tol=1e-12)  # 4 burns of 1 N on 18 kg for 30 s
    dist_m = sum(float((path[k + 1] - path[k]).norm()) for k in range(6)) * 1e3
    assert math.isclose(float(m[names.index("distance_per_agent_m")]), dist_m, rel_tol=1e-9)


def test_goal_sharing_off_hides_other_agents_goals_only():
    on = make_env("cw", n_agents=3, num_envs=2, seed=4, dtype=F64)
    off = make_env("cw", n_agents=3, num_envs=2, seed=4, dtype=F64, goal_sharing=False)
    a, b = on.reset()["agents", "node_features"], off.reset()["agents", "node_features"]
    assert torch.equal(a[..., :4], b[..., :4])
    for i in range(3):
        assert torch.equal(a[:, i, i], b[:, i, i])  # own goal kept
        others = [j for j in range(3) if j != i]
        assert torch.all(b[:, i, others, 4:] == 0)
    assert torch.equal(a[:, :, 3:, 4:], b[:, :, 3:, 4:])  # goals and obstacles unchanged


def test_observation_noise_only_on_the_noisy_agent_and_noise_agent_type():
    env = make_env("cw", n_agents=3, num_envs=256, seed=0, dtype=F64, noise_sigma=[0.5], noise_agent_type=True)
    td = env.reset()
    obs = td["agents", "observation"]
    true_pos = env.physical_state()["agent_pos"]
    err = obs[..., 2:4] - true_pos
    assert abs(float(err[:, 0].std()) - 0.5) < 0.05
    assert float(err[:, 1:].abs().max()) < 1e-12
    types = td["agents", "node_type"][0, 0]
    assert types[0].item() == 3 and types[1].item() == 0  # noise_agent, agent


@pytest.mark.parametrize("dynamics", ["cw", "cw_j2"])
def test_natural_obstacles_follow_drift_free_orbits(dynamics):
    """Natural obstacles start on drift-free relative orbits (x' = 0, y' = -2 n c x), whose closed form
    is the ellipse x = x0 cos wt, y = y0 - (2 n c / w) x0 sin wt, with w = n sqrt(2 - c^2) (c = 1, w = n
    for Clohessy-Wiltshire): the orbit centre (0, y - 2 n c x' / w^2) never moves along track, and
    after one period 2 pi / w every obstacle is back where it started."""
    r = R_EARTH_KM + 400.0
    n = math.sqrt(MU_EARTH_KM3_S2 / r**3)
    c = schweighart_sedwick_c(400.0, 45.0) if dynamics == "cw_j2" else 1.0
    w = n * math.sqrt(2.0 - c * c)
    steps = 64
    dt = 2.0 * math.pi / w / steps  # one period in `steps` steps
    env = make_env(dynamics, n_agents=1, n_obstacles=3, num_envs=8, seed=2, dtype=F64, obstacle_motion="natural",
                   dt_s=dt, episode_length=steps)
    env.reset()
    start = env.physical_state()
    x0, y0 = start["obstacle_pos"][..., 0], start["obstacle_pos"][..., 1]
    assert float(x0.abs().min()) > 0.0 and float(x0.abs().max()) > 0.3  # the ellipses are not degenerate
    assert torch.equal(start["obstacle_vel"][..., 0], torch.zeros_like(x0))
    torch.testing.assert_close(start["obstacle_vel"][..., 1], -2.0 * n * c * x0, rtol=1e-12, atol=0.0)
    for k in range(1, steps + 1):
        step(env, [[0]] * 8)
        ps = env.physical_state()
        (x, y), (vx, vy) = ps["obstacle_pos"].unbind(-1), ps["obstacle_vel"].unbind(-1)
        t = k * dt
        torch.testing.assert_close(x, x0 * math.cos(w * t), rtol=0.0, atol=1e-9, msg=f"x after {k} steps")
        torch.testing.assert_close(y, y0 - 2.0 * n * c / w * x0 * math.sin(w * t), rtol=0.0, atol=1e-9,
                                   msg=f"y after {k} steps")
        # no along-track drift: the centre of the ellipse stays at (0, y0)
        torch.testing.assert_close(y - 2.0 * n * c * vx / w**2, y0, rtol=0.0, atol=1e-9, msg=f"centre after {k} steps")
        torch.testing.assert_close(vy + 2.0 * n * c * x, torch.zeros_like(x), rtol=0.0, atol=1e-12)
        if k == steps // 2:  # half a period: mirrored through the centre, so they do move
            torch.testing.assert_close(x, -x0, rtol=0.0, atol=1e-9)
    torch.testing.assert_close(ps["obstacle_pos"], start["obstacle_pos"], rtol=0.0, atol=1e-9)
    torch.testing.assert_close(ps["obstacle_vel"], start["obstacle_vel"], rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_burns_per_agent_counts_non_null_actions(backend):
    env = make_env("cw", n_agents=2, n_obstacles=0, num_envs=1, dtype=F64, episode_length=5, backend=backend)
    env.reset()
    seq = [[1, 0], [0, 0], [3, 4], [2, 0], [0, 0]]  # agent 0 burns 3 times, agent 1 once
    _, m = run_episode(env, lambda k: [seq[k]])
    assert float(m["burns_per_agent"]) == 2.0
    assert math.isclose(float(m["delta_v_per_agent_mps"]), 2.0 * 30.0 / 18.0, rel_tol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sharing", ["individual", "team"])
def test_fuel_price_costs_exactly_fuel_per_burn_per_burn(backend, sharing):
    """Three agents on their goals earn +5 each whether they burn or not (one burn moves an agent
    25 m, inside the 50 m goal radius): burning costs exactly fuel_per_burn per burn."""
    goals = [[[0.3, 0.0], [-0.3, 0.0], [0.0, 0.4]]]
    fuel = 0.25
    env = make_env("cw", n_agents=3, n_obstacles=0, num_envs=1, dtype=F64, episode_length=1, fuel_per_burn=fuel,
                   reward_sharing=sharing, backend=backend)
    rewards, metrics = [], []
    for actions in ([[0, 0, 0]], [[1, 0, 3]]):
        env.reset()
        env.set_physical_state(agent_pos=goals, agent_vel=torch.zeros(1, 3, 2), landmark_pos=goals)
        outs, m = run_episode(env, lambda k: actions)
        assert float(m["success_end_rate"]) == 1.0  # every agent at its goal, burning or not
        rewards.append(outs[0]["next", "agents", "reward"][0, :, 0])
        metrics.append(m)
    burns = torch.tensor([1.0, 0.0, 1.0], dtype=F64)
    team = sharing == "team"
    assert torch.equal(rewards[0], torch.full((3,), 15.0 if team else 5.0, dtype=F64))  # no burn, no cost
    assert torch.equal(rewards[0] - rewards[1], fuel * (burns.sum().expand(3) if team else burns))
    assert float(metrics[0]["reward"] - metrics[1]["reward"]) == fuel * 2  # episode reward: the team sum
    assert math.isclose(float(metrics[1]["burns_per_agent"]), 2 / 3)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("task,sharing", [("rendezvous", "individual"), ("cluster", "team")])
def test_fuel_price_over_an_episode_is_fuel_per_burn_times_burns(backend, task, sharing):
    """Same scene, same actions, with and without a fuel price: rewards differ by the price of the burns."""
    fuel, b, n = 0.2, 6, 4
    kw = dict(dynamics="cw", task=task, n_agents=n, n_obstacles=2, num_envs=b, seed=1, dtype=F64,
              reward_sharing=sharing, backend=backend)
    priced, free = make_env(fuel_per_burn=fuel, **kw), make_env(**kw)
    priced.reset()
    free.reset()
    assert torch.equal(priced.state, free.state)
    gen = torch.Generator().manual_seed(3)
    actions = torch.randint(0, 5, (priced.steps_per_episode, b, n), generator=gen)
    outs_p, m_p = run_episode(priced, lambda k: actions[k])
    outs_f, m_f = run_episode(free, lambda k: actions[k])
    for k in range(priced.steps_per_episode):
        cost = fuel * (actions[k] > 0).to(F64)  # [B, N]
        if sharing == "team":
            cost = cost.sum(-1, keepdim=True).expand(b, n)
        diff = outs_f[k]["next", "agents", "reward"][..., 0] - outs_p[k]["next", "agents", "reward"][..., 0]
        torch.testing.assert_close(diff, cost, rtol=0, atol=1e-12)
    burns = (actions > 0).to(F64).sum(0)  # [B, N] per episode
    torch.testing.assert_close(m_f["reward"] - m_p["reward"], fuel * burns.sum(-1), rtol=0, atol=1e-10)
    torch.testing.assert_close(m_p["burns_per_agent"], burns.mean(-1), rtol=0, atol=0)
    torch.testing.assert_close(m_p["burns_per_agent"], m_f["burns_per_agent"], rtol=0, atol=0)
