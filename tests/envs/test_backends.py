"""The fused numba step and the plain torch step are two implementations of one environment.

Both draw their resets from the one sampler and the env's one generator, so from the same seed they
start from the same state (bit for bit), see the same actions and noise draws, and every output
(observations, graph, rewards, done flags, episode metrics, reset outputs included) and the
internal accumulators must agree over whole episodes: to 1e-10 in float64 (every registered task x
every dynamics model it allows x info_mode, and the reward/noise/motion variants) and to float32
rounding in float32 (the same grid), with not one contact, goal or edge decision flipped.
"""
from __future__ import annotations

import copy
import itertools
import pickle

import pytest
import torch

from spacemarl.envs import make_env
from spacemarl.envs import metrics as M
from spacemarl.envs.config import DYNAMICS, INFO_MODES
from spacemarl.envs.tasks import get_task, task_names
from spacemarl.errors import ConfigError

B = 12
F64 = torch.float64
# float32: the two step implementations round differently (summation order, fused products); over an
# episode the outputs drift apart by up to ~1e-5 (O(1) positions, velocities and rewards)
TOLERANCE = {torch.float64: dict(rtol=1e-10, atol=1e-12), torch.float32: dict(rtol=1e-4, atol=5e-5)}
# accumulator channels that count decisions (exact integers in either dtype)
COUNT_CHANNELS = [M.REACHED, M.COLL_STEPS, M.COLL_EVENTS, M.BURNS, M.CONNECTED]


def _paired(dtype=F64, **kw):
    fused = make_env(num_envs=B, seed=3, dtype=dtype, backend="numba", **kw)
    ref = make_env(num_envs=B, seed=3, dtype=dtype, backend="torch", **kw)
    assert fused.backend == "numba" and ref.backend == "torch"
    return fused, ref


def _assert_same(a, b, where):
    for key in a.keys(True, True):
        u, v = a[key], b[key]
        if u.dtype in (torch.bool, torch.long):
            assert torch.equal(u, v), f"{where}: {key} differs"
        else:
            torch.testing.assert_close(u, v, **TOLERANCE[u.dtype], msg=f"{where}: {key} differs")


def _at_goal(env) -> torch.Tensor:
    """[B, N] whether each agent is within the goal radius, from the env's own state and goals."""
    d = env.goal_pos - env.state[:, :env.n_agents, :2]
    return (d * d).sum(-1).sqrt() < env.goal_radius


def _flipped_decisions(fused, ref) -> dict[str, int]:
    """How many contact, goal and counted (accumulator) decisions differ between the backends now."""
    return {"contact": int((fused._prev_contact != ref._prev_contact).sum()),
            "at_goal": int((_at_goal(fused) != _at_goal(ref)).sum()),
            "counts": int((fused.acc[..., COUNT_CHANNELS] != ref.acc[..., COUNT_CHANNELS]).sum()),
            "comm_edges": int((fused.comm_edges != ref.comm_edges).sum())}


def _run_episodes(episodes: int = 2, dtype=F64, **kw) -> tuple[torch.Tensor, torch.Tensor, int, dict]:
    """Run both backends side by side from their own resets, comparing every output on the way;
    returns the last episode's metrics of each backend, the number of steps compared and the
    flipped decisions summed over all steps."""
    fused, ref = _paired(dtype, **kw)
    compared, flips = 0, dict.fromkeys(("contact", "at_goal", "counts", "comm_edges"), 0)
    gen = torch.Generator().manual_seed(11)
    tol = TOLERANCE[dtype]
    for ep in range(episodes):
        td_f, td_r = fused.reset(), ref.reset()
        assert torch.equal(fused.state, ref.state), f"{kw} reset {ep}: the backends reset to different states"
        _assert_same(td_f, td_r, f"{kw} reset {ep}")
        for step in range(fused.steps_per_episode):
            action = torch.randint(0, 5, (B, fused.n_agents), generator=gen)
            td_f.set(("agents", "action"), action)
            td_r.set(("agents", "action"), action.clone())
            out_f, out_r = fused.step(td_f)["next"], ref.step(td_r)["next"]
            where = f"{kw} episode {ep} step {step}"
            flipped = _flipped_decisions(fused, ref)  # the first place a rounding difference would show
            assert sum(flipped.values()) == 0, f"{where}: flipped decisions {flipped}"
            _assert_same(out_f, out_r, where)
            for k, v in flipped.items():
                flips[k] += v
            compared += 1
            td_f, td_r = out_f, out_r
        assert bool(td_f["done"].all())
        torch.testing.assert_close(fused.acc, ref.acc, **tol)
        torch.testing.assert_close(fused.comm_edges, ref.comm_edges, **tol)
        torch.testing.assert_close(fused.state, ref.state, **tol)
    return td_f["episode_metrics"], td_r["episode_metrics"], compared, flips


# every registered task (spacemarl/envs/tasks/) with every dynamics model it allows and every info mode
GRID = [(d, t, i) for d, t, i in itertools.product(DYNAMICS, task_names(), INFO_MODES)
        if get_task(t).dynamics is None or d in get_task(t).dynamics]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("dynamics,task,info_mode", GRID)
def test_backends_agree(dynamics, task, info_mode, dtype):
    fused, ref, steps, flips = _run_episodes(dtype=dtype, dynamics=dynamics, task=task, info_mode=info_mode,
                                             n_agents=3, n_obstacles=2)
    assert steps == 2 * get_task(task).episode_length
    torch.testing.assert_close(fused, ref, **TOLERANCE[dtype])
    assert sum(flips.values()) == 0, f"flipped decisions: {flips}"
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
    fused, ref, steps, flips = _run_episodes(**kw)
    assert steps == 2 * make_env(num_envs=1, **kw).steps_per_episode
    torch.testing.assert_close(fused, ref, rtol=1e-10, atol=1e-12)
    assert sum(flips.values()) == 0, f"flipped decisions: {flips}"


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


RESET_CASES = [dict(), dict(dtype=torch.float64, n_agents=5, n_obstacles=4),
               dict(task="trailing", goal_motion="natural", obstacle_motion="natural", noise_sigma=[0.05]),
               dict(scenario="crossing", n_agents=2, n_obstacles=3)]


@pytest.mark.parametrize("kw", RESET_CASES, ids=["default", "float64", "natural-noise", "crossing"])
def test_same_seed_gives_the_same_resets_on_both_backends(kw):
    """One sampler and one CPU generator: full and partial resets are identical on every backend."""
    kw = dict(kw)
    dtype = kw.pop("dtype", torch.float32)
    envs = [make_env(num_envs=33, seed=7, dtype=dtype, backend=b, **kw) for b in ("numba", "torch")]
    mask = torch.zeros(33, dtype=torch.bool)
    mask[::3] = True
    outs = []
    for env in envs:
        first = env.reset()
        s0 = env.state.clone()
        td = first.clone().set("_reset", mask.unsqueeze(-1))
        second = env.reset(td)
        outs.append((first, s0, second, env.state.clone()))
    (f1, s1, f2, s2), (r1, t1, r2, t2) = outs
    assert torch.equal(s1, t1) and torch.equal(s2, t2)
    assert torch.equal(s2[~mask], s1[~mask]) and not torch.equal(s2[mask], s1[mask])  # only masked worlds redrawn
    _assert_same(f1, r1, "full reset")
    _assert_same(f2, r2, "partial reset")


def test_other_dtypes_reset_to_the_float64_scenarios():
    """dtypes the kernels do not run (float16 here) are placed in float64, then rounded."""
    half = make_env(num_envs=8, seed=2, dtype=torch.float16)
    full = make_env(num_envs=8, seed=2, dtype=torch.float64)
    assert half.backend == "torch"
    half.reset(), full.reset()
    assert torch.equal(half.state, full.state.half())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_same_seed_gives_the_same_resets_on_cuda():
    cpu = make_env(num_envs=64, seed=7, backend="torch", noise_sigma=[0.05])
    gpu = make_env(num_envs=64, seed=7, backend="torch", noise_sigma=[0.05], device="cuda")
    cpu.reset(), gpu.reset()
    assert torch.equal(cpu.state, gpu.state.cpu())


def test_rng_state_restores_the_reset_and_noise_streams():
    """What checkpoints save (the env generator's state) replays the same resets and noise."""
    env = make_env(num_envs=16, seed=1, noise_sigma=[0.1, 0.1])
    env.reset()
    saved = env._rng.get_state()
    runs = []
    for _ in range(2):
        env._rng.set_state(saved)
        td = env.reset()
        runs.append((env.state.clone(), td["agents", "observation"].clone()))
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])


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


def _run_recorded(env, actions: list[torch.Tensor]) -> list[dict[str, torch.Tensor]]:
    """Reset, then step ``actions``; after each, the outputs, goals, physical state, recorded world-0
    trajectory and the env's own goal distances (snapshots)."""
    rows = []
    td = env.reset()
    for k in range(len(actions) + 1):
        if k:
            td.set(("agents", "action"), actions[k - 1])
            td = env.step(td)["next"]
        row = {f"out/{'/'.join(key) if isinstance(key, tuple) else key}": td[key].clone()
               for key in td.keys(True, True)}
        row |= {f"physical/{name}": v.clone() for name, v in env.physical_state().items()}
        row["goal_pos"] = env.goal_pos.clone()
        row["trajectory"] = env._traj[:env._traj_len[0]].clone()
        row["goal_dist"] = env._observe()[1].clone()
        rows.append(row)
    return rows


@pytest.mark.parametrize("task", ["rendezvous", "cluster"])
@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_deepcopied_and_unpickled_envs_run_like_the_original(backend, task):
    """A deep copy and a pickle round trip (taken mid-episode) reset and step exactly like the original:
    same observations, goals (rendezvous: views of the moving landmarks), physical state, recorded
    trajectory (what render_episode draws) and goal distances; and they share nothing with it."""
    env = make_env(num_envs=3, seed=5, dtype=F64, backend=backend, task=task, episode_length=5,
                   goal_motion="natural", obstacle_motion="natural", noise_sigma=[0.01])
    td = env.reset()
    env.step(td.set(("agents", "action"), torch.ones(3, 3, dtype=torch.long)))
    clones = {"deepcopy": copy.deepcopy(env), "pickle": pickle.loads(pickle.dumps(env))}
    actions = [torch.randint(0, 5, (3, 3), generator=torch.Generator().manual_seed(k)) for k in range(4)]
    want = _run_recorded(env, actions)
    final = env.state.clone()
    for row in want:  # the original itself is consistent: goals, trajectory and goal distances are live
        pos = row["physical/agent_pos"]
        if task == "rendezvous":
            torch.testing.assert_close(row["goal_pos"], row["physical/landmark_pos"])
        torch.testing.assert_close(row["goal_dist"], (row["goal_pos"] - pos).norm(dim=-1))
    torch.testing.assert_close(want[-1]["trajectory"][:, :3], torch.stack([r["physical/agent_pos"][0] for r in want]))
    for name, clone in clones.items():
        got = _run_recorded(clone, actions)
        for k, (g, w) in enumerate(zip(got, want)):
            assert g.keys() == w.keys()
            for key in w:
                assert torch.equal(g[key], w[key]), f"{name}: {key} differs after {k} steps"
        assert torch.equal(env.state, final), f"running the {name} changed the original"
