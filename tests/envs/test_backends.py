"""The fused numba step and the plain torch step are two implementations of one environment.

Both start from the same state and see the same actions and noise draws; every output (observations,
graph, rewards, done flags, episode metrics) and the internal accumulators must agree over whole
episodes, for every dynamics x task x info_mode and the reward/noise/motion variants.
"""
from __future__ import annotations

import itertools

import pytest
import torch

from spacemarl.envs import make_env
from spacemarl.envs.config import DYNAMICS, INFO_MODES, TASKS
from spacemarl.envs.sampling import sample_separated, sample_separated_sequential
from spacemarl.errors import ConfigError

B = 12


def _paired(**kw):
    fused = make_env(num_envs=B, seed=3, dtype=torch.float64, backend="numba", **kw)
    ref = make_env(num_envs=B, seed=3, dtype=torch.float64, backend="torch", **kw)
    assert fused.backend == "numba" and ref.backend == "torch"
    return fused, ref


def _assert_same(a, b, where):
    for key in a.keys(True, True):
        u, v = a[key], b[key]
        if u.dtype in (torch.bool, torch.long):
            assert torch.equal(u, v), f"{where}: {key} differs"
        else:
            torch.testing.assert_close(u, v, rtol=1e-10, atol=1e-12, msg=f"{where}: {key} differs")


def _run_episodes(episodes: int = 2, **kw) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Run both backends side by side, comparing every output on the way; returns the last
    episode's metrics of each backend and the number of steps compared."""
    fused, ref = _paired(**kw)
    compared = 0
    gen = torch.Generator().manual_seed(11)
    for ep in range(episodes):
        td_f = fused.reset()
        ref.reset()
        ref.state.copy_(fused.state)  # the two samplers draw differently; start both from one state
        fused.set_seed(100 + ep)
        ref.set_seed(100 + ep)
        td_f = fused.set_physical_state(agent_pos=fused.physical_state()["agent_pos"])
        td_r = ref.set_physical_state(agent_pos=fused.physical_state()["agent_pos"])
        _assert_same(td_f, td_r, f"{kw} reset {ep}")
        for step in range(fused.steps_per_episode):
            action = torch.randint(0, 5, (B, fused.n_agents), generator=gen)
            td_f.set(("agents", "action"), action)
            td_r.set(("agents", "action"), action.clone())
            out_f, out_r = fused.step(td_f)["next"], ref.step(td_r)["next"]
            _assert_same(out_f, out_r, f"{kw} episode {ep} step {step}")
            compared += 1
            td_f, td_r = out_f, out_r
        assert bool(td_f["done"].all())
        torch.testing.assert_close(fused.acc, ref.acc, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(fused.comm_edges, ref.comm_edges)
        torch.testing.assert_close(fused.state, ref.state, rtol=1e-10, atol=1e-12)
    return td_f["episode_metrics"], td_r["episode_metrics"], compared


@pytest.mark.parametrize("dynamics,task,info_mode",
                         list(itertools.product(DYNAMICS, TASKS, INFO_MODES)))
def test_backends_agree(dynamics, task, info_mode):
    fused, ref, steps = _run_episodes(dynamics=dynamics, task=task, info_mode=info_mode, n_agents=3, n_obstacles=2)
    assert steps == 2 * (25 if task == "rendezvous" else 30)
    torch.testing.assert_close(fused, ref, rtol=1e-10, atol=1e-12)
    assert bool((fused[:, 0] >= 0).all() & (fused[:, 0] <= 1).all())  # success rate is a fraction


@pytest.mark.parametrize("variant", [
    dict(noise_sigma=[0.02, 0.0, 0.05], noise_agent_type=True, goal_sharing=False),
    dict(goal_motion="natural", obstacle_motion="natural", reward_variant="piecewise"),
    dict(reward_variant="single", reward_sharing="individual", obstacle_motion="natural"),
    dict(task="cluster", n_agents=7, noise_sigma=[0.03]),  # Hungarian matching path (N > 6)
    dict(dynamics="ground", n_agents=5, n_obstacles=4, sensing_radius_km=2.0),  # many contacts and edges
    dict(n_agents=1, n_obstacles=0),
    dict(collision_distance_km=0.6, agent_separation_km=0.0, goal_separation_km=0.0),  # collisions every step
    dict(fuel_per_burn=0.3, reward_variant="piecewise"),  # a fuel price on every burn (SPEC 6)
])
def test_backends_agree_on_variants(variant):
    kw = dict(dynamics="cw", task="rendezvous", info_mode="graph", n_agents=3, n_obstacles=3) | variant
    fused, ref, steps = _run_episodes(**kw)
    assert steps == 2 * make_env(num_envs=1, **kw).steps_per_episode
    torch.testing.assert_close(fused, ref, rtol=1e-10, atol=1e-12)


def test_float32_backends_agree_closely():
    fused = make_env(num_envs=64, seed=0, backend="numba")
    ref = make_env(num_envs=64, seed=0, backend="torch")
    fused.reset()
    ref.reset()
    ref.state.copy_(fused.state)
    td_f = fused.set_physical_state(agent_pos=fused.physical_state()["agent_pos"])
    td_r = ref.set_physical_state(agent_pos=fused.physical_state()["agent_pos"])
    for _ in range(fused.steps_per_episode):
        a = torch.randint(0, 5, (64, 3))
        td_f.set(("agents", "action"), a)
        td_r.set(("agents", "action"), a)
        td_f, td_r = fused.step(td_f)["next"], ref.step(td_r)["next"]
        torch.testing.assert_close(td_f["agents", "node_features"], td_r["agents", "node_features"],
                                   rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(td_f["episode_metrics"], td_r["episode_metrics"], rtol=1e-4, atol=1e-4)


def test_auto_backend_and_bad_choices():
    assert make_env(num_envs=2).backend == "numba"  # CPU default
    with pytest.raises(ConfigError, match="backend='gpu'.*auto, torch, numba"):
        make_env(num_envs=2, backend="gpu")
    with pytest.raises(ConfigError, match="needs device 'cpu'.*device='meta'"):
        make_env(num_envs=2, backend="numba", device="meta")
    assert make_env(num_envs=2, dtype=torch.float16).backend == "torch"  # kernels: float32/64 only
    with pytest.raises(ConfigError, match="dtype float32 or float64.*float16"):
        make_env(num_envs=2, dtype=torch.float16, backend="numba")
    with pytest.raises(ConfigError, match="contact_margin=0.0"):
        make_env(num_envs=2, dynamics="ground", contact_margin=0.0)


@pytest.mark.parametrize("sampler", [sample_separated, sample_separated_sequential])
def test_samplers_keep_separations_and_bounds(sampler):
    g = torch.Generator().manual_seed(0)
    sep = torch.full((7, 7), 0.3, dtype=torch.float64)
    sep[4:, 4:] = 0.0  # the last three need not avoid each other
    fixed = torch.rand(3000, 2, 2, generator=g, dtype=torch.float64) * 0.2
    pts = sampler(3000, 7, 0.8, sep, g, torch.float64, torch.device("cpu"), fixed=fixed, fixed_separation=0.25)
    assert pts.shape == (3000, 7, 2) and float(pts.abs().max()) <= 0.8
    d = torch.cdist(pts, pts)
    need = (sep > 0) & ~torch.eye(7, dtype=torch.bool)
    assert float(d[:, need].min()) >= 0.3
    assert float(torch.cdist(pts, fixed).min()) >= 0.25


@pytest.mark.parametrize("sampler", [sample_separated, sample_separated_sequential])
def test_samplers_place_sequentially(sampler):
    """Two points 0.5 apart in [-1, 1]^2: the first is uniform; the second is uniform off its disc."""
    g = torch.Generator().manual_seed(1)
    sep = torch.tensor([[0.0, 0.5], [0.5, 0.0]], dtype=torch.float64)
    pts = sampler(40000, 2, 1.0, sep, g, torch.float64, torch.device("cpu"))
    first, second = pts[:, 0], pts[:, 1]
    assert abs(float(first.var(0).mean()) - 1 / 3) < 0.01  # U(-1, 1) variance
    assert float((first - second).norm(dim=-1).min()) >= 0.5
    # first point in the corner square [0.5, 1]^2: the second lands there with probability
    # (area of the corner square outside the disc) / (area of the arena outside the disc)
    corner = (first > 0.5).all(-1)
    in_corner = (second[corner] > 0.5).all(-1).double().mean()
    # Monte Carlo estimate of that ratio, averaged over first points in the corner
    u = torch.rand(corner.sum(), 4000, 2, generator=g, dtype=torch.float64) * 2 - 1
    free = (u - first[corner].unsqueeze(1)).norm(dim=-1) >= 0.5
    expected = ((u > 0.5).all(-1) & free).double().sum(1) / free.double().sum(1)
    assert abs(float(in_corner) - float(expected.mean())) < 0.01


def test_multithreaded_kernels_agree_with_reference():
    """From PARALLEL_MIN_WORLDS worlds and 2 torch threads, the prange kernels run; same results."""
    from spacemarl.envs.fused import PARALLEL_MIN_WORLDS
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        b = PARALLEL_MIN_WORLDS + 37  # blocks of unequal size
        fused = make_env(num_envs=b, seed=0, dtype=torch.float64, backend="numba", n_agents=4,
                         noise_sigma=[0.01, 0.02])
        ref = make_env(num_envs=b, seed=0, dtype=torch.float64, backend="torch", n_agents=4,
                       noise_sigma=[0.01, 0.02])
        assert fused._fused._parallel()
        fused.reset()
        ref.reset()
        ref.state.copy_(fused.state)
        fused.set_seed(5)
        ref.set_seed(5)  # same noise draws from here on
        td_f = fused.set_physical_state(agent_pos=fused.physical_state()["agent_pos"])
        td_r = ref.set_physical_state(agent_pos=fused.physical_state()["agent_pos"])
        gen = torch.Generator().manual_seed(2)
        for step in range(fused.steps_per_episode):
            a = torch.randint(0, 5, (b, 4), generator=gen)
            td_f.set(("agents", "action"), a)
            td_r.set(("agents", "action"), a)
            td_f, td_r = fused.step(td_f)["next"], ref.step(td_r)["next"]
            _assert_same(td_f, td_r, f"parallel step {step}")
        assert bool(td_f["done"].all())
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_out_of_range_action_is_a_clear_error_and_steps_nothing(backend):
    env = make_env(num_envs=4, backend=backend)
    td = env.reset()
    before = env.state.clone()
    action = torch.zeros(4, 3, dtype=torch.long)
    action[2, 1] = 7
    td.set(("agents", "action"), action)
    with pytest.raises((ValueError, IndexError), match="7|out of"):
        env.step(td)
    assert torch.equal(env.state, before) and bool((env.t == 0).all())


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_action_encodings_agree(backend):
    """Indices [B, N], indices [B, N, 1] and one-hot [B, N, 5] (bool or float) give the same step."""
    idx = torch.randint(0, 5, (6, 3), generator=torch.Generator().manual_seed(0))
    encodings = [idx, idx.unsqueeze(-1), torch.nn.functional.one_hot(idx, 5).bool(),
                 torch.nn.functional.one_hot(idx, 5).float()]
    outs = []
    for action in encodings:
        env = make_env(num_envs=6, seed=4, backend=backend)
        td = env.reset()
        td.set(("agents", "action"), action)
        outs.append(env.step(td)["next", "agents", "node_features"])
    for out in outs[1:]:
        assert torch.equal(out, outs[0])
    env = make_env(num_envs=6, backend=backend)
    td = env.reset()
    td.set(("agents", "action"), torch.zeros(6, 3, 2, dtype=torch.long))
    with pytest.raises(ValueError, match=r"action shape \(6, 3, 2\).*valid"):
        env.step(td)


def test_ground_contact_uses_the_state_as_written():
    """Writing env.state directly (no set_physical_state) is honoured by both backends' contact forces."""
    outs = []
    for backend in ("numba", "torch"):
        env = make_env(dynamics="ground", n_agents=2, n_obstacles=0, num_envs=1, dtype=torch.float64,
                       backend=backend)
        env.reset()
        env.state[0, :2] = torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.05, 0.0, 0.0, 0.0]], dtype=torch.float64)
        td = env.reset()  # fresh observation td; then overwrite the state again without observing
        env.state[0, :2] = torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.05, 0.0, 0.0, 0.0]], dtype=torch.float64)
        td.set(("agents", "action"), torch.zeros(1, 2, dtype=torch.long))
        env.step(td)
        outs.append(env.state[0, :2].clone())
    torch.testing.assert_close(outs[0], outs[1], rtol=1e-10, atol=1e-12)
    assert float(outs[0][0, 0]) < 0.0 < float(outs[0][1, 0])  # overlapping agents are pushed apart


def test_deepcopy_and_pickle_keep_the_fused_env_working():
    import copy
    import pickle
    env = make_env(num_envs=3, episode_length=3)
    for clone in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        td = clone.reset()
        start = clone.state.clone()
        for _ in range(3):
            td.set(("agents", "action"), torch.ones(3, 3, dtype=torch.long))
            td = clone.step(td)["next"]
        assert bool(td["done"].all()) and not torch.equal(clone.state, start)


def test_dense_resets_are_placed_by_both_samplers():
    for backend in ("numba", "torch"):
        env = make_env(num_envs=64, n_agents=12, n_obstacles=0, agent_spawn_km=0.5, agent_separation_km=0.25,
                       backend=backend)
        env.reset()
        pos = env.physical_state()["agent_pos"]
        d = torch.cdist(pos, pos) + torch.eye(12) * 9
        assert float(d.min()) >= 0.25
