"""The off-policy learners' rewards in the asynchronous env (SPEC 7): standardised over the rewards agents
receive (their decisions; not the zeros of the steps between them), 0 where none is received, and, with
``between_decisions=accumulate``, the rewards between two decisions added to the earlier one. Checked
against hand values and a per-step loop."""
from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict

from spacemarl.algorithms.dgn import DGNConfig
from spacemarl.config import BUDGETS, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import AsyncEnvConfig
from spacemarl.training.experiment import Experiment


def _learner(tmp_path, between: str, normalise: bool):
    b = replace(BUDGETS["smoke"], num_envs=4, total_frames=2 * 4 * 20, eval_episodes=2)
    algo = DGNConfig(warmup_episodes=0, batch_episodes=4, buffer_episodes=16, double_q=False,
                     reward_normalization=normalise)
    cfg = validate(RunConfig(env=AsyncEnvConfig(episode_length=20, mu_max=3, between_decisions=between),
                             algorithm=algo, model=ModelConfig(name="mlp", recurrent=False, hidden=16), budget=b,
                             run_dir=str(tmp_path), logger=LoggerConfig(backends=[], progress_bar=False)))
    return Experiment(cfg).algorithm


def _group(reward, valid, active):
    e, t, n = reward.shape
    return TensorDict({"reward": reward.unsqueeze(-1), "valid": valid, "active": active}, [e, t, n])


def test_reward_moments_skip_the_steps_between_decisions(tmp_path):
    al = _learner(tmp_path / "drop", "drop", True)
    assert not al.rewards_between_decisions
    # one world, 4 steps, 1 agent acting at steps 0 and 2 (rewards 5 and 7), coasting at 1 and 3 (0: dropped)
    r = torch.tensor([[[5.0], [0.0], [7.0], [0.0]]])
    active = torch.tensor([[[True], [False], [True], [False]]])
    valid = torch.ones_like(active)
    ep = TensorDict({"agents": _group(r, valid, active), "is_init": torch.zeros(1, 4, 1, dtype=torch.bool),
                     "done": torch.zeros(1, 4, 1, dtype=torch.bool), "terminated": torch.zeros(1, 4, 1, dtype=torch.bool)},
                    [1, 4])
    al.buffer.buffer.empty()
    al.buffer.extend(ep, ["agents"], al.reward_sample)
    mean, std = al.buffer.reward_moments("agents")
    assert float(mean) == pytest.approx(6.0) and float(std) == pytest.approx(2 ** 0.5)
    got = al.rewards(ep.get("agents"), "agents")[0, :, 0]
    s = 2 ** 0.5 + 1e-6
    assert torch.allclose(got, torch.tensor([-1 / s, 0.0, 1 / s, 0.0]))  # no reward where none is received
    assert torch.equal(al.decision_rewards(ep.get("agents"), "agents"), al.rewards(ep.get("agents"), "agents"))


def test_rewards_between_decisions_go_to_the_earlier_decision(tmp_path):
    al = _learner(tmp_path / "acc", "accumulate", False)
    assert al.rewards_between_decisions
    g = torch.Generator().manual_seed(0)
    e, t, n = 3, 9, 3
    r = torch.randn(e, t, n, generator=g)
    active = torch.rand(e, t, n, generator=g) < 0.4
    active[:, 0] = True
    valid = torch.ones(e, t, n, dtype=torch.bool)
    valid[0, 5:, 1] = False  # world 0's agent 1 finishes at step 5: no reward after
    active &= valid
    gd = _group(r, valid, active)
    got = al.decision_rewards(gd, "agents")
    for w in range(e):
        for i in range(n):
            for s in range(t):
                if not active[w, s, i]:
                    assert got[w, s, i] == 0
                    continue
                want = r[w, s, i].clone()
                for u in range(s + 1, t):  # until the agent's next decision (or the end)
                    if active[w, u, i]:
                        break
                    if valid[w, u, i]:
                        want += r[w, u, i]
                assert torch.allclose(got[w, s, i], want), (w, s, i)



def test_decision_rewards_are_standardised_as_sums(tmp_path):
    """With rewards between decisions and standardisation, a decision's reward is its raw sum standardised
    by the moments of the sums (not a sum of standardised steps, whose shift would grow with the interval)."""
    al = _learner(tmp_path / "accn", "accumulate", True)
    assert al.bootstraps_at_decisions  # DGN
    # 1 agent, 6 steps: decisions at 1 and 4 (not at 0: rewards before the first decision belong to none)
    r = torch.tensor([[[9.0], [1.0], [2.0], [3.0], [4.0], [5.0]]])
    active = torch.tensor([[[False], [True], [False], [False], [True], [False]]])
    ep = TensorDict({"agents": _group(r, torch.ones_like(active), active),
                     "is_init": torch.zeros(1, 6, 1, dtype=torch.bool), "done": torch.zeros(1, 6, 1, dtype=torch.bool),
                     "terminated": torch.zeros(1, 6, 1, dtype=torch.bool)}, [1, 6])
    al.buffer.buffer.empty()
    al.buffer.extend(ep, ["agents"], al.reward_sample)
    mean, std = al.buffer.reward_moments("agents")
    assert float(mean) == pytest.approx(7.5) and float(std) == pytest.approx(torch.tensor([6.0, 9.0]).std().item())
    got = al.decision_rewards(ep.get("agents"), "agents")[0, :, 0]
    s = float(std) + 1e-6
    assert torch.allclose(got, torch.tensor([0.0, (6 - 7.5) / s, 0.0, 0.0, (9 - 7.5) / s, 0.0]))
