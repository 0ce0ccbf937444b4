"""Agent groups and active/valid masks in the learner: references, invariances, a two-group toy that trains."""
import copy
from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value.functional import generalized_advantage_estimate

from spacemarl.algorithms.mappo import MAPPOConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import EnvConfig
from spacemarl.training.experiment import Experiment
from spacemarl.training.ppo_update import masked_gae, policy_loss
from spacemarl.training.rollout import collect
from tests.training.toy_groups import ToyGroupsConfig


def _episodes(b=3, t=12, n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    r, v = torch.randn(b, t, n, generator=g, dtype=torch.float64), torch.randn(b, t, n, generator=g, dtype=torch.float64)
    done = torch.zeros(b, t, dtype=torch.bool)
    done[:, 5], done[:, -1] = True, True  # two episodes of 6 steps
    return r, v, done, g


def test_masked_gae_is_torchrl_gae_when_every_step_is_live():
    r, v, done, _ = _episodes()
    adv, ret = masked_gae(r, v, done, torch.ones_like(r, dtype=torch.bool), 0.97, 0.9)
    tl = lambda x: x.permute(0, 2, 1).unsqueeze(-1)  # noqa: E731  [B, N, T, 1]
    nxt = torch.cat([v[:, 1:], torch.zeros_like(v[:, :1])], 1)
    d = done.unsqueeze(1).expand(-1, r.shape[-1], -1).unsqueeze(-1)
    ref_adv, ref_ret = generalized_advantage_estimate(0.97, 0.9, tl(v), tl(nxt), tl(r), done=d, terminated=d)
    # TorchRL builds its discount factors in float32: agreement to its rounding (ours is float64)
    assert torch.allclose(adv, ref_adv.squeeze(-1).permute(0, 2, 1), atol=1e-6)
    assert torch.allclose(ret, ref_ret.squeeze(-1).permute(0, 2, 1), atol=1e-6)


def test_masked_gae_runs_over_each_agents_own_decisions():
    """Reference: take each agent's live steps out, run plain GAE on that shorter sequence
    (an episode ends where its last live step is), and put the results back."""
    r, v, done, g = _episodes(seed=1)
    live = torch.rand(r.shape, generator=g) < 0.6
    gamma, lam = 0.95, 0.8
    adv, ret = masked_gae(r, v, done, live, gamma, lam)
    episode = done.long().cumsum(1) - done.long()  # episode index of each step
    for b in range(r.shape[0]):
        for i in range(r.shape[2]):
            steps = [t for t in range(r.shape[1]) if live[b, t, i]]
            ref, nv, na = {}, 0.0, 0.0
            for k in reversed(range(len(steps))):
                t = steps[k]
                last = k == len(steps) - 1 or episode[b, steps[k + 1]] != episode[b, t]
                nv_t, na_t = (0.0, 0.0) if last else (nv, na)
                a = float(r[b, t, i]) + gamma * nv_t - float(v[b, t, i]) + gamma * lam * na_t
                ref[t], nv, na = a, float(v[b, t, i]), a
            for t in range(r.shape[1]):
                want = ref.get(t, 0.0)
                assert adv[b, t, i].item() == pytest.approx(want, abs=1e-12)
                assert ret[b, t, i].item() == pytest.approx(want + float(v[b, t, i]) if t in ref else 0.0, abs=1e-12)


def test_gae_carries_rewards_between_decisions_to_the_earlier_one():
    """carry (between_decisions=accumulate): a decision's reward is the sum of the rewards of its own step
    and of the carried steps up to the agent's next decision in the episode; then plain GAE over the
    decisions (the reference is the compressed-sequence GAE above, with summed rewards)."""
    r, v, done, g = _episodes(seed=2)
    live = torch.rand(r.shape, generator=g) < 0.5
    carry = ~live & (torch.rand(r.shape, generator=g) < 0.7)  # the rest: not valid, dropped
    gamma, lam = 0.95, 0.8
    adv, ret = masked_gae(r, v, done, live, gamma, lam, carry)
    episode = done.long().cumsum(1) - done.long()
    for b in range(r.shape[0]):
        for i in range(r.shape[2]):
            steps = [t for t in range(r.shape[1]) if live[b, t, i]]
            ref, nv, na = {}, 0.0, 0.0
            for k in reversed(range(len(steps))):
                t = steps[k]
                later = [s for s in range(t + 1, r.shape[1]) if episode[b, s] == episode[b, t]
                         and (k == len(steps) - 1 or s < steps[k + 1])]
                rew = float(r[b, t, i]) + sum(float(r[b, s, i]) for s in later if carry[b, s, i])
                last = k == len(steps) - 1 or episode[b, steps[k + 1]] != episode[b, t]
                nv_t, na_t = (0.0, 0.0) if last else (nv, na)
                a = rew + gamma * nv_t - float(v[b, t, i]) + gamma * lam * na_t
                ref[t], nv, na = a, float(v[b, t, i]), a
            for t in range(r.shape[1]):
                assert adv[b, t, i].item() == pytest.approx(ref.get(t, 0.0), abs=1e-12)
    # no carried step: the same as without carry
    assert torch.equal(masked_gae(r, v, done, live, gamma, lam, torch.zeros_like(live))[0],
                       masked_gae(r, v, done, live, gamma, lam)[0])


def test_policy_loss_is_torchrls_clip_ppo_loss_when_unmasked():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(6, 10, 3, 5, generator=g, requires_grad=True)
    action = torch.randint(0, 5, (6, 10, 3), generator=g)
    old = torch.log_softmax(logits.detach() + 0.3 * torch.randn(logits.shape, generator=g), -1).gather(
        -1, action.unsqueeze(-1)).squeeze(-1)
    adv = torch.randn(6, 10, 3, generator=g)
    ours = policy_loss(logits, action, old, adv, torch.ones_like(adv, dtype=torch.bool), 0.2, 0.01)
    module = TensorDictModule(lambda x: x, in_keys=["logits_in"], out_keys=["logits"])
    actor = ProbabilisticActor(module, in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                               return_log_prob=False)
    ref = ClipPPOLoss(actor, None, clip_epsilon=0.2, entropy_coeff=0.01, critic_coeff=None, normalize_advantage=False)
    ref.set_keys(action="action", sample_log_prob="sample_log_prob", advantage="advantage")
    flat = TensorDict({"logits_in": logits.reshape(-1, 5), "action": action.reshape(-1),
                       "sample_log_prob": old.reshape(-1), "advantage": adv.reshape(-1, 1)}, batch_size=[180])
    out = ref(flat)
    assert torch.allclose(ours["loss_objective"], out["loss_objective"], atol=1e-6)
    assert torch.allclose(ours["loss_entropy"], out["loss_entropy"], atol=1e-6)


def _experiment(tmp_path, model="graph", info_mode="graph", n_agents=3):
    b = replace(BUDGETS["smoke"], num_envs=4)
    cfg = validate(RunConfig(env=EnvConfig(info_mode=info_mode, n_agents=n_agents, n_obstacles=2),
                             algorithm=MAPPOConfig(name="mappo", ppo_epochs=1), model=ModelConfig(name=model),
                             budget=b, run_dir=str(tmp_path), logger=LoggerConfig(backends=[], progress_bar=False)))
    return Experiment(cfg)


def _gradients(algo, data: TensorDict) -> list[torch.Tensor]:
    """Gradient of the first PPO minibatch loss over the whole rollout (one chunk per world)."""
    algo = copy.deepcopy(algo)
    data = data.clone()
    with torch.no_grad():
        critic_h = algo._values_and_targets(data, "agents")
    c = algo.a.chunk_length
    b, t = data.batch_size
    chunks = data.reshape(b, t // c, c).reshape(-1, c)
    h = critic_h.reshape(-1, *critic_h.shape[2:])
    algo.optimizer.zero_grad()
    (algo._actor_loss(chunks, "agents")["total"] + algo._critic_loss(chunks, "agents", h)["total"]).backward()
    return [torch.zeros_like(p) if p.grad is None else p.grad.clone()
            for p in list(algo.actors.parameters()) + list(algo.critics.parameters())]


def _insert_agent(data: TensorDict, junk: torch.Generator) -> TensorDict:
    """``data`` with one more agent (entity index N, after the real agents), all garbage, valid=False."""
    a = data.get("agents")
    b, t, n = a.batch_size
    e = a.get("node_type").shape[-1]

    def rand(*shape, dtype=torch.float32):
        return torch.randn(*shape, generator=junk).to(dtype) * 7

    def add_row(x, filler):  # along the agent dim (2)
        return torch.cat([x, filler], 2)

    def add_node(x, filler):  # along the entity dim (3), at index n
        return torch.cat([x[:, :, :, :n], filler, x[:, :, :, n:]], 3)

    nf = add_node(a.get("node_features"), rand(b, t, n, 1, a.get("node_features").shape[-1]))
    nf = add_row(nf, rand(b, t, 1, e + 1, nf.shape[-1]))
    nt = add_node(a.get("node_type"), torch.zeros(b, t, n, 1, dtype=torch.long))
    nt = add_row(nt, torch.randint(0, 3, (b, t, 1, e + 1), generator=junk))
    em = add_node(a.get("edge_mask"), torch.ones(b, t, n, 1, dtype=torch.bool))  # garbage edges into real agents
    em = add_row(em, torch.ones(b, t, 1, e + 1, dtype=torch.bool))
    ed = add_node(a.get("edge_dist"), rand(b, t, n, 1).abs())
    ed = add_row(ed, rand(b, t, 1, e + 1).abs())
    out = {"node_features": nf, "node_type": nt, "edge_mask": em, "edge_dist": ed,
           "observation": add_row(a.get("observation"), rand(b, t, 1, a.get("observation").shape[-1])),
           "action": add_row(a.get("action"), torch.randint(0, 5, (b, t, 1), generator=junk)),
           "sample_log_prob": add_row(a.get("sample_log_prob"), -rand(b, t, 1).abs()),
           "actor_h": add_row(a.get("actor_h"), rand(b, t, 1, a.get("actor_h").shape[-1])),
           "reward": add_row(a.get("reward"), rand(b, t, 1, 1)),
           "active": add_row(a.get("active"), torch.ones(b, t, 1, dtype=torch.bool)),
           "valid": add_row(a.get("valid"), torch.zeros(b, t, 1, dtype=torch.bool))}
    new = data.clone()
    new.set("agents", TensorDict(out, batch_size=[b, t, n + 1]))
    return new


def test_masked_out_garbage_agents_change_no_gradient(tmp_path):
    ex = _experiment(tmp_path)
    data = collect(ex.env, ex.algorithm.collection_policy(), 2, ex.algorithm.stored_keys)
    base = _gradients(ex.algorithm, data)
    padded = _gradients(ex.algorithm, _insert_agent(data, torch.Generator().manual_seed(3)))
    for g0, g1 in zip(base, padded):
        assert torch.allclose(g0, g1, atol=1e-6, rtol=1e-5), (g0 - g1).abs().max()
    # the check has teeth: the same garbage agent marked valid changes the gradient
    live = _insert_agent(data, torch.Generator().manual_seed(3))
    live.set(("agents", "valid"), torch.ones_like(live.get(("agents", "valid"))))
    assert any(not torch.allclose(a, b, atol=1e-6) for a, b in zip(base, _gradients(ex.algorithm, live)))


def test_garbage_at_inactive_steps_changes_no_gradient(tmp_path):
    ex = _experiment(tmp_path)
    data = collect(ex.env, ex.algorithm.collection_policy(), 2, ex.algorithm.stored_keys)
    a = data.get("agents")
    g = torch.Generator().manual_seed(5)
    inactive = torch.rand(a.batch_size, generator=g) < 0.3
    inactive[:, 0] = False  # every agent decides at an episode's first step
    a.set("active", ~inactive)
    base = _gradients(ex.algorithm, data)
    junk = data.clone()
    j = junk.get("agents")
    m = inactive
    for key in ("observation", "reward", "sample_log_prob", "edge_dist"):
        x = j.get(key)
        mm = m.view(*m.shape, *([1] * (x.dim() - 3)))
        j.set(key, torch.where(mm, torch.randn(x.shape, generator=g).to(x.dtype) * 9, x))
    j.set("action", torch.where(m, torch.randint(0, 5, m.shape, generator=g), j.get("action")))
    # an inactive agent's own view and its node as every other agent sees it
    nf = j.get("node_features").clone()
    n = m.shape[-1]
    noise = torch.randn(nf.shape, generator=g) * 9
    own_row = m.view(*m.shape, 1, 1).expand_as(nf)
    as_node = torch.zeros_like(own_row)
    as_node[..., :n, :] = m.view(*m.shape[:2], 1, n, 1).expand(*m.shape[:2], n, n, nf.shape[-1])
    j.set("node_features", torch.where(own_row | as_node, noise, nf))
    after = _gradients(ex.algorithm, junk)
    for g0, g1 in zip(base, after):
        assert torch.allclose(g0, g1, atol=1e-6, rtol=1e-5), (g0 - g1).abs().max()
    junk.set(("agents", "active"), torch.ones_like(m))  # the same garbage, counted: the gradient moves
    assert any(not torch.allclose(x, y, atol=1e-6) for x, y in zip(base, _gradients(ex.algorithm, junk)))


def test_two_groups_with_different_observation_and_action_sizes_train(tmp_path):
    b = replace(BUDGETS["smoke"], num_envs=32, total_frames=32 * 10 * 25, eval_every=1000, checkpoint_every=1000,
                eval_episodes=64)
    cfg = validate(RunConfig(env=ToyGroupsConfig(), algorithm=MAPPOConfig(name="mappo", ppo_epochs=4, chunk_length=5),
                             model=ModelConfig(name="mlp"), budget=b, run_dir=str(tmp_path),
                             logger=LoggerConfig(backends=["csv"], progress_bar=False)))
    ex = Experiment(cfg)
    assert set(ex.algorithm.actors) == {"pointers", "pickers"}
    assert ex.algorithm.actors["pointers"].core.head.out_features == 4
    assert ex.algorithm.actors["pickers"].core.head.out_features == 6
    before = ex.evaluate()["success_rate"]
    final, frames = ex.run()
    assert before < 0.4 and final["success_rate"] >= 0.9, (before, final)


def test_every_tensor_of_a_rollout_and_an_update_is_on_the_configured_device(tmp_path):
    """Device plumbing: env, networks, optimiser state, generators and rollout on cfg.device."""
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for dev in devices:
        ex = Experiment(replace(_experiment(tmp_path / dev).cfg, device=dev))
        want = torch.device(dev)
        data = collect(ex.env, ex.algorithm.collection_policy(), ex.episodes_per_iter, ex.algorithm.stored_keys)
        assert all(v.device.type == want.type for v in data.values(True, True))
        ex.algorithm.update(data)
        algo = ex.algorithm
        tensors = [*algo.actors.parameters(), *algo.critics.parameters(), *algo.normalizers.buffers()]
        tensors += [s for st in algo.optimizer.state.values() for s in st.values() if isinstance(s, torch.Tensor)
                    and s.dim() > 0]
        assert all(t.device.type == want.type for t in tensors)
        assert algo.sample_gen.device.type == want.type
