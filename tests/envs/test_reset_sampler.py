"""The reset sampler (:func:`spacemarl.envs.sampling.sample_separated`): separations and bounds hold,
and its placements follow plain sequential rejection sampling (each point uniform on the part of the
arena its earlier points leave free), checked against a plain-Python sampler and Monte Carlo estimates."""
from __future__ import annotations

import math
import random
import types

import pytest
import torch

from spacemarl.envs import make_env
from spacemarl.envs.sampling import sample_separated
from spacemarl.errors import ConfigError

F64 = torch.float64

@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_sampler_keeps_separations_and_bounds(dtype):
    g = torch.Generator().manual_seed(0)
    sep = torch.full((7, 7), 0.3, dtype=F64)
    sep[4:, 4:] = 0.0  # the last three need not avoid each other
    fixed = torch.rand(3000, 2, 2, generator=g, dtype=dtype) * 0.2
    pts = sample_separated(3000, 7, 0.8, sep, g, dtype, torch.device("cpu"), fixed=fixed, fixed_separation=0.25)
    assert pts.shape == (3000, 7, 2) and pts.dtype == dtype and float(pts.abs().max()) <= 0.8
    d = torch.cdist(pts.double(), pts.double())
    need = (sep > 0) & ~torch.eye(7, dtype=torch.bool)
    assert float(d[:, need].min()) >= 0.3 * (1 - 1e-6)
    assert float(torch.cdist(pts.double(), fixed.double()).min()) >= 0.25 * (1 - 1e-6)


def _sequential_in_plain_python(n: int, sep: list[list[float]], half_width: float, seed: int) -> torch.Tensor:
    """Reference sequential placement: point k is redrawn uniformly until it keeps sep[k][j] from
    every point j < k placed before it. [n, K, 2]."""
    rng, out = random.Random(seed), []
    for _ in range(n):
        pts: list[tuple[float, float]] = []
        while len(pts) < len(sep):
            x, y = rng.uniform(-half_width, half_width), rng.uniform(-half_width, half_width)
            if all((x - a) ** 2 + (y - b) ** 2 >= sep[len(pts)][j] ** 2 for j, (a, b) in enumerate(pts)):
                pts.append((x, y))
        out.append(pts)
    return torch.tensor(out, dtype=F64)


def test_sampler_matches_a_plain_python_sequential_sampler():
    """Four points in [-1, 1]^2: point 1 must be 1.2 from point 0, points 2 and 3 0.5 from point 1 and
    each other (not from point 0). Sequential placement leaves points 2 and 3 uniform off point 1's
    disc, independent of where point 1's rejected candidates fell (near point 0); a round-based sampler
    that redraws all conflicting points at once also keeps them off those earlier positions of point 1,
    i.e. away from point 0 (P(|p_k - p_0| < 1) about 0.04 too low)."""
    sep = [[0.0, 1.2, 0.0, 0.0], [1.2, 0.0, 0.5, 0.5], [0.0, 0.5, 0.0, 0.5], [0.0, 0.5, 0.5, 0.0]]
    n = 20000
    ref = _sequential_in_plain_python(n, sep, 1.0, seed=0)
    pts = sample_separated(n, 4, 1.0, torch.tensor(sep, dtype=F64), torch.Generator().manual_seed(5), F64,
                           torch.device("cpu"))
    for k in (2, 3):
        got = float(((pts[:, k] - pts[:, 0]).norm(dim=-1) < 1.0).double().mean())
        want = float(((ref[:, k] - ref[:, 0]).norm(dim=-1) < 1.0).double().mean())
        se = math.sqrt(2 * want * (1 - want) / n)  # of the difference of two independent estimates
        assert abs(got - want) < 4 * se, f"point {k}: P(|p - p0| < 1) = {got:.4f}, sequential {want:.4f}"
    for k in (1, 2, 3):  # and where the points land: the marginal of |p_k| matches too
        got = float((pts[:, k].norm(dim=-1) < 0.6).double().mean())
        want = float((ref[:, k].norm(dim=-1) < 0.6).double().mean())
        assert abs(got - want) < 4 * math.sqrt(2 * want * (1 - want) / n), f"point {k}: P(|p| < 0.6)"


@pytest.fixture(scope="module")
def four_agents_reference() -> torch.Tensor:
    """Plain-Python sequential placement of 4 agents 0.8 km apart in the default 2 x 2 km arena."""
    sep = [[0.0 if i == j else 0.8 for j in range(4)] for i in range(4)]
    return _sequential_in_plain_python(20000, sep, 1.0, seed=0)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_env_resets_are_sequential_placements(backend, four_agents_reference):
    """The env's reset distribution itself: 4 agents 0.8 km apart (no obstacles) have the same mean
    distance from the centre and mean pairwise distance as plain sequential placement. (Redrawing
    whole worlds whenever a short pool of candidates ran out favoured roomy, spread-out worlds:
    the last agent sat about 7.5 standard errors closer to the centre.)"""
    ref = four_agents_reference
    env = make_env(num_envs=ref.shape[0], seed=0, dtype=F64, backend=backend, n_agents=4, n_obstacles=0,
                   agent_separation_km=0.8)
    env.reset()
    pts = env.physical_state()["agent_pos"]
    stats = {f"|p{k}|": lambda p, k=k: p[:, k].norm(dim=-1) for k in range(4)}
    stats["mean pairwise distance"] = lambda p: torch.cdist(p, p).sum((1, 2)) / 12
    for name, f in stats.items():
        a, b = f(pts), f(ref)
        z = float((a.mean() - b.mean()) / ((a.var() + b.var()) / a.numel()).sqrt())
        assert abs(z) < 4, f"{name}: mean {float(a.mean()):.4f}, sequential placement {float(b.mean()):.4f} (z = {z:.1f})"


def test_sampler_places_each_point_uniformly_off_the_earlier_ones():
    """Four points 0.8 apart in [-1, 1]^2. Given the points before it, sequential placement puts the
    last one uniformly on the free part of the square, so P(it lands within 1.2 of point 0) equals
    the average over samples of |free and within 1.2| / |free| (estimated here by Monte Carlo from the
    sampled points themselves). The round-based sampler misses by about 7 standard errors."""
    g = torch.Generator().manual_seed(1)
    k, n, m = 3, 40000, 64  # m candidates per sample: their noise adds only 1/m to the variance
    sep = torch.full((4, 4), 0.8, dtype=F64)
    pts = sample_separated(n, 4, 1.0, sep, g, F64, torch.device("cpu"))
    assert abs(float(pts[:, 0].var(0).mean()) - 1 / 3) < 0.01  # point 0: U(-1, 1) variance
    mc = torch.Generator().manual_seed(2)
    observed, expected = [], []
    for rows in torch.split(pts, 8000):
        u = torch.rand(rows.shape[0], m, 2, generator=mc, dtype=F64) * 2 - 1  # candidates for point k
        dx, dy = u[..., 0, None] - rows[:, None, :k, 0], u[..., 1, None] - rows[:, None, :k, 1]
        d2 = dx * dx + dy * dy  # [rows, m, k] squared distances to the earlier points
        free = (d2 >= 0.8**2).all(-1)
        near = d2[..., 0] < 1.2**2
        ok = free.sum(1) > 0  # rows with some free candidate (a condition on the earlier points only)
        expected.append((free & near).sum(1)[ok] / free.sum(1)[ok])
        observed.append(((rows[:, k] - rows[:, 0]).norm(dim=-1) < 1.2)[ok].double())
    diff = torch.cat(observed) - torch.cat(expected)
    z = float(diff.mean() / (diff.std() / math.sqrt(diff.numel())))
    assert abs(z) < 4, f"last point near point 0: {float(diff.mean()):+.4f} from sequential placement (z = {z:.1f})"


def test_sampler_restarts_jammed_worlds_and_rejects_impossible_separations():
    """Two points 2.2 apart in [-1, 1]^2: a first point near the centre leaves no room for the second;
    such worlds start over, and every world ends with a valid pair. 3 km apart never fits."""
    cpu = torch.device("cpu")
    pts = sample_separated(200, 2, 1.0, torch.tensor([[0.0, 2.2], [2.2, 0.0]]), torch.Generator().manual_seed(0),
                           F64, cpu)
    assert float((pts[:, 0] - pts[:, 1]).norm(dim=-1).min()) >= 2.2
    with pytest.raises(ConfigError, match="could not place 2 entities.*smaller separations"):
        sample_separated(2, 2, 1.0, torch.tensor([[0.0, 3.0], [3.0, 0.0]]), torch.Generator().manual_seed(0), F64, cpu)
    on_gpu = types.SimpleNamespace(device=torch.device("cuda", 0))  # stands in for a CUDA generator
    with pytest.raises(ValueError, match="needs a CPU generator.*cuda:0.*valid: torch.Generator"):
        sample_separated(2, 2, 1.0, torch.zeros(2, 2), on_gpu, F64, cpu)


def test_dense_resets_are_placed_by_both_samplers():
    for backend in ("numba", "torch"):
        env = make_env(num_envs=64, n_agents=12, n_obstacles=0, agent_spawn_km=0.5, agent_separation_km=0.25,
                       backend=backend)
        env.reset()
        pos = env.physical_state()["agent_pos"]
        d = torch.cdist(pos, pos) + torch.eye(12) * 9
        assert float(d.min()) >= 0.25
