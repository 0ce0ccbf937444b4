"""Value normaliser against closed-form weighted moments (MAPPO's ValueNorm, both decay modes)."""
import pytest
import torch

from spacemarl.training.value_norm import ValueNormalizer


def _reference(batches, beta, per_element):
    """Debiased exponential moments, written out: weight of batch k = (1 - w_k) prod_{j>k} w_j."""
    ws = [beta ** (b.numel() if per_element else 1) for b in batches]
    mean = mean_sq = debias = 0.0
    for b, w in zip(batches, ws):
        b = b.double()
        mean = w * mean + (1 - w) * float(b.mean())
        mean_sq = w * mean_sq + (1 - w) * float((b * b).mean())
        debias = w * debias + (1 - w)
    m = mean / debias
    return m, max(mean_sq / debias - m * m, 1e-2)


@pytest.mark.parametrize("per_element", [True, False])
def test_moments_match_closed_form(per_element):
    g = torch.Generator().manual_seed(0)
    batches = [torch.randn(40, generator=g) * 3 + k for k in range(5)]
    beta = 0.99
    vn = ValueNormalizer(beta=beta, per_element=per_element)
    for b in batches:
        vn.update(b)
    mean, var = _reference(batches, beta, per_element)
    x = torch.tensor([0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(vn.normalize(x), (x - mean) / var ** 0.5, rtol=1e-12)
    assert torch.allclose(vn.denormalize(vn.normalize(x)), x, rtol=1e-12)


def test_per_update_decay_is_beta_not_beta_to_the_batch_size():
    """MAPPO's default (per_element_update=False): a batch of 1000 weighs like a batch of 1."""
    small, big = ValueNormalizer(beta=0.9, per_element=False), ValueNormalizer(beta=0.9, per_element=False)
    for vn, n in ((small, 1), (big, 1000)):
        vn.update(torch.full((n,), 2.0))
        vn.update(torch.full((n,), 4.0))
    assert torch.allclose(small.mean / small.debias, big.mean / big.debias)
    # weights 0.1*0.9 and 0.1, debiased: (2*0.09 + 4*0.1) / 0.19
    assert float(big.mean / big.debias) == pytest.approx((2 * 0.09 + 4 * 0.1) / 0.19)


def test_masked_entries_never_enter_the_statistics():
    x = torch.tensor([[1.0, 1e6], [3.0, -1e6]])
    mask = torch.tensor([[True, False], [True, False]])
    a, b = ValueNormalizer(beta=0.9), ValueNormalizer(beta=0.9)
    a.update(x, mask)
    b.update(torch.tensor([1.0, 3.0]))
    for k in ("mean", "mean_sq", "debias"):
        assert torch.equal(getattr(a, k), getattr(b, k))
