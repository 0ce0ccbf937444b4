"""Exact stepping against closed-form solutions (SPEC 2)."""
import math

import pytest
import torch

from spacemarl.envs import make_env
from spacemarl.envs.dynamics import cw_closed_form
from spacemarl.envs.units import J2_EARTH, MU_EARTH_KM3_S2, R_EARTH_KM, schweighart_sedwick_c

F64 = torch.float64


def _run(env, action: int, steps: int, pos0, vel0):
    env.reset()
    env.set_physical_state(agent_pos=pos0, agent_vel=vel0)
    act = torch.full((1, env.n_agents), action, dtype=torch.long)
    for _ in range(steps):
        env.step(env.full_action_spec.zero().set(("agents", "action"), act))
    return env.physical_state()


@pytest.mark.parametrize("action,accel", [(0, (0.0, 0.0)), (1, (1.0, 0.0)), (4, (0.0, -1.0)), (3, (0.0, 1.0))])
def test_cw_matches_closed_form_over_episode(action, accel):
    env = make_env("cw", "rendezvous", n_agents=1, n_obstacles=0, num_envs=1, dtype=F64)
    steps = env.steps_per_episode
    pos0 = torch.tensor([[[0.31, -0.57]]], dtype=F64)
    vel0 = torch.tensor([[[2.1e-4, -3.3e-4]]], dtype=F64)  # km/s
    ps = _run(env, action, steps, pos0, vel0)
    n = math.sqrt(MU_EARTH_KM3_S2 / (R_EARTH_KM + 400.0) ** 3)
    a_kms2 = torch.tensor(accel, dtype=F64) * (1.0 / 18.0) * 1e-3  # 1 N on 18 kg, in km/s^2
    ref = cw_closed_form(torch.cat([pos0[0, 0], vel0[0, 0]]), n, steps * 30.0, a_kms2)
    got = torch.cat([ps["agent_pos"][0, 0], ps["agent_vel"][0, 0]])
    rel = ((got - ref).abs() / ref.abs().clamp_min(1e-12)).max()
    assert rel < 1e-9, (got, ref)


def test_cw_j2_equals_cw_at_critical_inclination():
    i_crit = math.degrees(0.5 * math.acos(-1.0 / 3.0))  # 1 + 3 cos 2i = 0
    assert abs(schweighart_sedwick_c(400.0, i_crit) - 1.0) < 1e-15
    a = make_env("cw", num_envs=1, dtype=F64)
    b = make_env("cw_j2", num_envs=1, dtype=F64, inclination_deg=i_crit)
    assert torch.allclose(a._phi, b._phi, rtol=0, atol=1e-14)
    assert torch.allclose(a._gamma, b._gamma, rtol=0, atol=1e-14)


@pytest.mark.parametrize("incl", [0.0, 28.5, 90.0])
def test_cw_j2_against_schweighart_sedwick_closed_form(incl):
    """In-plane SS solution: y' = -2nc x + k, x'' + (2 - c^2) n^2 x = 2nck, integrated by hand."""
    env = make_env("cw_j2", n_agents=1, n_obstacles=0, num_envs=1, dtype=F64, inclination_deg=incl)
    r = R_EARTH_KM + 400.0
    s = 3 * J2_EARTH * R_EARTH_KM**2 / (8 * r**2) * (1 + 3 * math.cos(2 * math.radians(incl)))
    c = math.sqrt(1 + s)
    n = math.sqrt(MU_EARTH_KM3_S2 / r**3)
    x0, y0, vx0, vy0 = 0.4, -0.2, 1.0e-4, -2.0e-4
    steps = env.steps_per_episode
    ps = _run(env, 0, steps, torch.tensor([[[x0, y0]]], dtype=F64), torch.tensor([[[vx0, vy0]]], dtype=F64))
    t = steps * 30.0
    k = vy0 + 2 * n * c * x0
    w = n * math.sqrt(2 - c * c)
    xp = 2 * n * c * k / w**2
    x = xp + (x0 - xp) * math.cos(w * t) + vx0 / w * math.sin(w * t)
    int_x = xp * t + (x0 - xp) * math.sin(w * t) / w + vx0 / w**2 * (1 - math.cos(w * t))
    y = y0 - 2 * n * c * int_x + k * t
    got = ps["agent_pos"][0, 0]
    assert abs(got[0] - x) / abs(x) < 1e-9 and abs(got[1] - y) / abs(y) < 1e-9
    # Sign and size of the J2 effect: c > 1 below the critical inclination, c < 1 above it.
    assert (c > 1) == (incl < 54.7356)
    if incl == 0.0:
        assert abs(s - 1.5 * J2_EARTH * (R_EARTH_KM / r) ** 2) < 1e-15
        assert 1.4e-3 < s < 1.5e-3


def test_ground_damped_coast_is_geometric_series():
    env = make_env("ground", n_agents=1, n_obstacles=0, num_envs=1, dtype=F64, contact_force=0.0)
    v0 = 0.2 / 300.0  # 0.2 L/tau in km/s
    ps = _run(env, 0, 10, torch.tensor([[[0.0, 0.0]]], dtype=F64), torch.tensor([[[v0, 0.0]]], dtype=F64))
    d, dt = 0.25, 0.1
    expect = 0.2 * dt * sum((1 - d) ** k for k in range(1, 11))
    assert abs(float(ps["agent_pos"][0, 0, 0]) - expect) < 1e-12


def test_ground_burn_accelerates_like_space():
    """Same acceleration per burn on the ground and in space: 5 L/tau^2 (1 N / 18 kg)."""
    g = make_env("ground", num_envs=1, dtype=F64)
    s = make_env("cw", num_envs=1, dtype=F64)
    assert abs(g.accel - 5.0) < 1e-9 and abs(s.accel - 5.0) < 1e-9
    assert abs(s.delta_v_per_burn_mps - 30.0 / 18.0) < 1e-12
