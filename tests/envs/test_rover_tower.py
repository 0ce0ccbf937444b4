"""Rover-Tower (SPEC 7, the MAAC multi_speaker_listener scenario): hand-built scenes, one rule each."""
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from spacemarl.envs import RoverTowerEnv, env_families
from spacemarl.errors import ConfigError

from .rover_tower_scenes import EM, FAR, MSG, N, PERM, THR, make, rover_parts, scene, step


# ---------------------------------------------------------------- family, specs, settings
def test_family_registered_and_specs_sync_and_async():
    assert "rover_tower" in env_families()
    for mode in ("sync", "async"):
        env = make(num_envs=3, mode=mode)
        assert isinstance(env, RoverTowerEnv)
        assert env.group_map == {"rovers": [f"rover_{i}" for i in range(N)], "towers": [f"tower_{i}" for i in range(N)]}
        assert env.observation_spec["rovers", "observation"].shape == (3, N, N + MSG + 4)
        assert env.observation_spec["towers", "observation"].shape == (3, N, N + 4)
        assert env.full_action_spec["rovers", "action"].n == 5 and env.full_action_spec["towers", "action"].n == 5
        assert env.steps_per_episode == (25 if mode == "sync" else 125)
        check_env_specs(env, seed=None)


@pytest.mark.parametrize("kw, words", [
    (dict(mode="bogus"), ["env.mode='bogus'", "sync, async"]),
    (dict(n_pairs=0), ["env.n_pairs=0", ">= 1"]),
    (dict(accel_quirk="yes"), ["env.accel_quirk='yes'", "False, True"]),
    (dict(info_mode="global"), ["env.info_mode='global'", "local, graph"]),
    (dict(mode="async", mu_resample="often"), ["env.mu_resample='often'", "episode, action"]),
    (dict(mode="async", between_decisions="keep"), ["env.between_decisions='keep'", "drop, accumulate"]),
    (dict(mu_max=3), ["env.mu_max=3", "env.mode=async"]),
    (dict(damping=1.5), ["env.damping=1.5", "[0.0, 1.0]"]),
])
def test_bad_settings_name_the_value_and_the_choices(kw, words):
    with pytest.raises(ConfigError) as e:
        make(**kw)
    for w in words:
        assert w in str(e.value)


# ---------------------------------------------------------------- pairing, goals, observations
def test_pairing_and_goal_per_pair_in_the_observations():
    env = make(num_envs=1)
    lm = torch.tensor([[0.1, 0.2], [0.3, -0.4], [-0.5, 0.6], [0.7, 0.8], [-0.9, -0.1], [0.2, -0.3]])
    rpos = torch.tensor([[0.0, 0.1], [0.2, 0.3], [0.4, 0.5], [0.6, 0.7]])
    goal = torch.tensor([5, 1, 1, 3])  # two pairs share landmark 1
    td = scene(env, landmarks=lm, rover_pos=rpos, goal=goal)
    rov, tow = td["rovers", "observation"][0], td["towers", "observation"][0]
    for i, r in enumerate(PERM):
        assert tow[i, :N].argmax() == r and tow[i, :N].sum() == 1  # tower i's rover, one-hot
        assert torch.equal(tow[i, N:N + 2], rpos[r])  # its rover's position
        assert torch.equal(tow[i, N + 2:], lm[goal[i]])  # its pair's goal
        onehot, msg, pos, vel = rover_parts(rov[r])
        assert onehot.argmax() == i and onehot.sum() == 1  # rover r's tower
        assert torch.equal(msg, torch.zeros(MSG)) and torch.equal(pos, rpos[r]) and torch.equal(vel, torch.zeros(2))


def test_random_pairing_and_independent_goals_each_episode():
    env = make(num_envs=400, seed=3)
    env.reset()
    s = env.state
    tr, goal = s["tower_rover"], s["goal"]
    assert torch.equal(tr.sort(-1).values, torch.arange(N).expand(400, N))  # a permutation per world
    assert torch.equal(s["rover_tower"].gather(1, tr), torch.arange(N).expand(400, N))  # its inverse
    assert len({tuple(p) for p in tr.tolist()}) > 20  # random pairings (24 possible)
    assert goal.min() == 0 and goal.max() == 5
    shared = torch.tensor([len(set(g)) < N for g in goal.tolist()]).float().mean()
    assert 0.6 < shared < 0.85  # independent draws: P(some two pairs share) = 1 - 360/1296 = 0.72
    for k in ("rover_pos", "tower_pos", "landmarks"):
        assert s[k].abs().max() <= 1.0 and s[k].std() > 0.5  # U[-1, 1]^2
    env.reset()
    assert not torch.equal(env.state["tower_rover"], tr)  # redrawn each episode


# ---------------------------------------------------------------- messages
def test_tower_message_reaches_its_rover_exactly_one_step_later():
    env = make(num_envs=1)
    td = scene(env, landmarks=FAR)
    assert torch.equal(rover_parts(td["rovers", "observation"])[1], torch.zeros(1, N, MSG))
    sent = torch.tensor([[3, 1, 4, 2]])  # tower i's message
    nxt = step(env, towers=sent)
    msg = rover_parts(nxt["rovers", "observation"][0])[1]
    for i, r in enumerate(PERM):
        assert torch.equal(msg[r], torch.eye(MSG)[sent[0, i]])  # in its rover's next observation
    nxt2 = step(env, towers=torch.tensor([[0, 0, 0, 0]]))
    assert torch.equal(rover_parts(nxt2["rovers", "observation"][0])[1], torch.eye(MSG)[[0] * N])


def test_reward_per_pair_and_the_plus_10_threshold():
    env = make(num_envs=1)
    lm = torch.zeros(6, 2)
    # rover PERM[i] at distance^2 d2[i] from the origin (every pair's goal: landmark 0), at rest
    d2 = torch.tensor([THR - 1e-3, THR + 1e-3, 0.0, 1.0])
    rpos = torch.zeros(N, 2)
    rpos[PERM, 0] = d2.sqrt()
    scene(env, landmarks=lm, rover_pos=rpos, goal=torch.zeros(N, dtype=torch.long))
    nxt = step(env)  # no-op at rest: nobody moves
    expect = -d2 + 10.0 * (d2 < THR).float()
    assert torch.allclose(nxt["towers", "reward"][0, :, 0], expect, atol=1e-5)
    assert torch.allclose(nxt["rovers", "reward"][0, PERM, 0], expect, atol=1e-5)  # both members
    assert expect[0] > 9 and expect[1] < 0


def test_towers_do_not_move():
    env = make(num_envs=4, seed=1)
    env.reset()
    before = env.state["tower_pos"]
    g = torch.Generator().manual_seed(0)
    for _ in range(10):
        step(env, rovers=torch.randint(0, 5, (4, N), generator=g), towers=torch.randint(0, 5, (4, N), generator=g))
    assert torch.equal(env.state["tower_pos"], before)


def test_blind_rovers_do_not_see_their_goal():
    envs = [make(num_envs=1), make(num_envs=1)]
    lm = torch.rand(6, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    lm2 = lm.clone()
    lm2[:, 0] = -lm2[:, 0]  # every goal moved
    outs = [scene(envs[0], landmarks=lm), scene(envs[1], landmarks=lm2)]
    assert torch.equal(outs[0]["rovers", "observation"], outs[1]["rovers", "observation"])
    assert not torch.equal(outs[0]["towers", "observation"], outs[1]["towers", "observation"])
    for k in range(5):
        act = torch.tensor([[k % 5, (k + 1) % 5, (k + 2) % 5, (k + 3) % 5]])
        o = [step(e, rovers=act, towers=act) for e in envs]
        assert torch.equal(o[0]["rovers", "observation"], o[1]["rovers", "observation"])


# ---------------------------------------------------------------- physics
@pytest.mark.parametrize("quirk", [False, True])
def test_mpe_physics_of_one_step(quirk):
    env = make(num_envs=1, accel_quirk=quirk)
    a = 1.5 * 1.5 if quirk else 1.5
    v0 = torch.tensor([[0.5, 0.2], [0.0, -0.3], [1.2, 0.0], [0.0, 0.0]])
    p0 = torch.tensor([[0.1, 0.1], [-0.2, 0.3], [0.0, 0.0], [0.4, -0.4]])
    scene(env, landmarks=FAR, rover_pos=p0, rover_vel=v0)
    nxt = step(env, rovers=torch.tensor([[1, 4, 1, 3]]))  # +x, -y, +x, +y
    u = torch.tensor([[1.0, 0.0], [0.0, -1.0], [1.0, 0.0], [0.0, 1.0]])
    v = v0 * 0.75 + u * a * 0.1  # damping 0.25, accel, dt 0.1, mass 1
    speed = v.norm(dim=-1, keepdim=True)
    v = torch.where(speed > 1.0, v / speed, v)  # max speed 1
    assert speed[2] > 1.0  # the clip is exercised
    p = p0 + v * 0.1
    _, _, pos, vel = rover_parts(nxt["rovers", "observation"][0])
    assert torch.allclose(vel, v, atol=1e-6) and torch.allclose(pos, p, atol=1e-6)


# ---------------------------------------------------------------- success and T
def test_success_and_episode_fraction():
    env = make(num_envs=2, episode_length=4)
    lm = torch.zeros(6, 2)
    rpos = torch.tensor([[0.1, 0.0], [0.0, 0.1], [0.2, 0.0], [0.0, 0.2]])
    scene(env, landmarks=lm, rover_pos=rpos, goal=torch.zeros(N, dtype=torch.long))
    # world 1: rover 3 starts far away (never arrives at rest)
    env._s["rover_pos"][1, 3] = torch.tensor([0.9, 0.9])
    for _ in range(4):
        nxt = step(env)
    assert bool(nxt["done"].all())
    em = nxt["episode_metrics"]
    assert em[0, EM["success_rate"]] == 1 and em[1, EM["success_rate"]] == 0
    assert em[0, EM["success_end_rate"]] == 1
    assert torch.allclose(em[0, EM["episode_fraction"]], torch.tensor(0.25))  # all arrive at step 1 of 4
    assert torch.allclose(em[1, EM["episode_fraction"]], torch.tensor((3 * 0.25 + 1.0) / 4))  # never: 1
    assert em[0, EM["comm_frequency"]] == 1  # sync: every pair channel every step
    assert torch.allclose(em[0, EM["reward"]], torch.tensor(4 * (10 * 4 - (0.01 + 0.01 + 0.04 + 0.04))), atol=1e-4)
    assert torch.allclose(em[0, EM["reward_per_agent"]], em[0, EM["reward"]] / 4)


# ---------------------------------------------------------------- async
def test_async_message_passes_only_when_both_act():
    env = make(num_envs=1, mode="async", episode_length=6)
    env.reset()
    # rovers then towers: rover PERM[0] = 2 acts every 2 steps, tower 0 every 3: both at t = 0 and 6
    mu = torch.tensor([[1, 1, 2, 1, 3, 1, 1, 1]])
    td = scene(env, landmarks=FAR, mu=mu, next_due=torch.zeros(1, 2 * N, dtype=torch.long))
    msgs = []
    act_log = []
    for t in range(6):
        act_log.append((td["rovers", "active"][0].clone(), td["towers", "active"][0].clone()))
        td = step(env, towers=torch.full((1, N), 1 + t % 4))
        msgs.append(rover_parts(td["rovers", "observation"][0])[1])
    rov_act = torch.stack([a[0] for a in act_log])  # [T, n]
    tow_act = torch.stack([a[1] for a in act_log])
    assert rov_act[:, 2].tolist() == [True, False, True, False, True, False]
    assert tow_act[:, 0].tolist() == [True, False, False, True, False, False]
    # pair 0 (tower 0 -> rover 2): both act only at t = 0: the t = 0 message (1) stays to the end
    for t in range(6):
        assert torch.equal(msgs[t][2], torch.eye(MSG)[1])
    # the other pairs act every step: each step's message arrives
    for t in range(6):
        assert torch.equal(msgs[t][0], torch.eye(MSG)[1 + t % 4])
    # f_comm: 3 channels x 6 steps + 1 (pair 0 at t = 0) over 4 channels x 6 steps
    assert torch.allclose(td["episode_metrics"][0, EM["comm_frequency"]], torch.tensor(19 / 24))


def test_async_inactive_rover_coasts_and_rewards_only_at_decisions():
    env = make(num_envs=1, mode="async", episode_length=4)
    env.reset()
    mu = torch.tensor([[2, 2, 2, 2, 1, 1, 1, 1]])
    scene(env, landmarks=FAR, mu=mu, next_due=torch.zeros(1, 2 * N, dtype=torch.long),
          rover_vel=torch.zeros(N, 2), rover_pos=torch.zeros(N, 2))
    step(env, rovers=1)  # t = 0: rovers act (+x)
    v1 = env.state["rover_vel"].clone()
    nxt = step(env, rovers=1)  # t = 1: rovers inactive: +x ignored, they coast
    assert torch.allclose(env.state["rover_vel"], v1 * 0.75)
    assert torch.equal(nxt["rovers", "reward"], torch.zeros(1, N, 1))  # dropped between decisions
    assert bool((nxt["towers", "reward"] < 0).all())  # the towers acted at t = 1


def test_async_schedule_is_the_shared_one():
    env = make(num_envs=64, seed=2, mode="async", max_active=3)
    td = env.reset()
    for _ in range(10):
        act = torch.cat([td["rovers", "active"], td["towers", "active"]], -1)
        assert int(act.sum(-1).max()) <= 3  # max_active over rovers and towers together
        td = step(env, rovers=1, towers=1)
    assert env.intervals.min() >= 1 and env.intervals.max() <= 5


# ---------------------------------------------------------------- seeding and partial resets
def test_seeding_rng_state_and_partial_resets():
    a, b, c = make(num_envs=3, seed=7), make(num_envs=3, seed=7), make(num_envs=3, seed=8)
    ta, tb, tc = a.reset(), b.reset(), c.reset()
    assert torch.equal(ta["towers", "observation"], tb["towers", "observation"])
    assert not torch.equal(ta["towers", "observation"], tc["towers", "observation"])
    state = a.get_rng_state()
    first = a.reset()["towers", "observation"]
    a.set_rng_state(state)
    assert torch.equal(a.reset()["towers", "observation"], first)
    # partial reset: only world 1 is redrawn; the others keep their state and step count
    for _ in range(3):
        step(a, rovers=1)
    before = a.state
    obs_before = a._observe()["rovers"]["observation"].clone()
    mask = torch.tensor([False, True, False])
    a.reset(a.full_done_spec.zero().set("_reset", mask.unsqueeze(-1)))
    after = a.state
    for k in ("rover_pos", "rover_vel", "landmarks", "tower_rover", "goal", "message"):
        assert torch.equal(after[k][[0, 2]], before[k][[0, 2]]), k
    assert after["t"].tolist() == [3, 0, 3]
    assert not torch.equal(after["rover_pos"][1], before["rover_pos"][1])
    assert torch.equal(after["rover_vel"][1], torch.zeros(N, 2))
    obs_after = a._observe()["rovers"]["observation"]
    assert torch.equal(obs_after[[0, 2]], obs_before[[0, 2]])
    assert not torch.equal(obs_after[1], obs_before[1])


# ---------------------------------------------------------------- the oracle: the env is solvable
def oracle_towers(obs, stop=0.0):
    """Each tower sends the direction of its goal from its rover, quantised to the rover's actions:
    1 +x, 2 -x, 3 +y, 4 -y along the larger error (0: stay, within ``stop`` squared)."""
    e = obs[..., N + 2:N + 4] - obs[..., N:N + 2]
    ax = e[..., 0].abs() >= e[..., 1].abs()
    m = torch.where(ax, torch.where(e[..., 0] > 0, 1, 2), torch.where(e[..., 1] > 0, 3, 4))
    return torch.where(e.square().sum(-1) < stop, 0, m)


def run_oracle(env, random_rovers=False):
    td = env.reset()
    g = torch.Generator().manual_seed(0)
    while True:
        msg = rover_parts(td["rovers", "observation"])[1]
        rovers = msg.argmax(-1)  # follow the last message (none yet: no-op)
        if random_rovers:
            rovers = torch.randint(0, 5, rovers.shape, generator=g)
        td = step(env, rovers=rovers, towers=oracle_towers(td["towers", "observation"]))
        if bool(td["done"].all()):
            return td["episode_metrics"]


def test_oracle_solves_the_task():
    # SPEC 7 physics (accel 1.5) reaches at most 1.26 (sum of the axis distances) in 25 steps, and
    # two rovers in U[-1, 1]^2 are further apart than that often: no policy reaches 0.9 over 4 rovers
    # in 25 steps (the per-rover reach bound: 0.77; all four: 0.35). With time enough (50 steps) the
    # oracle succeeds in >= 0.9 of episodes; in 25 steps it matches the bound.
    em = run_oracle(make(num_envs=500, seed=11, episode_length=50))
    assert em[:, EM["success_rate"]].mean() >= 0.9
    em25 = run_oracle(make(num_envs=500, seed=11))
    s25 = em25[:, EM["success_rate"]].mean()
    assert 0.28 < s25 < 0.42
    quirk = run_oracle(make(num_envs=500, seed=11, accel_quirk=True))[:, EM["success_rate"]].mean()
    assert quirk > 0.7
    rand = run_oracle(make(num_envs=500, seed=11), random_rovers=True)[:, EM["success_rate"]].mean()
    assert rand < 0.1 < s25
