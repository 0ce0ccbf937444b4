"""Rejection sampling of reset positions with minimum separations (SPEC 1).

``sample_separated`` (any device): all worlds and entities at once. Every round, each point that
is too close to a point of lower index (or to a fixed point) is redrawn; the lowest-index point
never moves, so the procedure terminates like sequential placement but runs as batched rounds.
``sample_separated_sequential`` (CPU): true sequential placement in a compiled kernel, each point
taking the next of a pool of candidates drawn from the same torch generator; worlds whose pool
runs out are redrawn. Both keep every required separation; the tests check each.
"""
from __future__ import annotations

import math

import torch

from spacemarl.errors import ConfigError

MAX_ROUNDS = 1000
PACKING_DENSITY = math.pi / (2.0 * math.sqrt(3.0))  # hexagonal packing, the densest in the plane


def check_packable(count: int, half_width: float, separation: float, what: str) -> None:
    """Clear error when ``count`` discs of diameter ``separation`` cannot fit the square arena."""
    if count <= 1 or separation <= 0:
        return
    side = 2.0 * half_width + separation
    capacity = PACKING_DENSITY * side * side / (math.pi * (separation / 2.0) ** 2)
    if count > capacity:
        raise ConfigError(
            f"{count} {what} cannot be {separation} km apart inside a {2 * half_width:g} km square "
            f"(at most about {int(capacity)} fit); use fewer entities or a smaller separation")


def sample_separated(n_worlds: int, count: int, half_width: float, separation: torch.Tensor,
                     generator: torch.Generator, dtype: torch.dtype, device: torch.device,
                     fixed: torch.Tensor | None = None, fixed_separation: float = 0.0) -> torch.Tensor:
    """Draw [n_worlds, count, 2] points in U(-half_width, half_width)^2.

    ``separation`` [count, count]: minimum distance required between points i and j (0: none).
    ``fixed`` [n_worlds, F, 2]: points already placed that every new point must keep
    ``fixed_separation`` from.
    """
    def draw(k: int) -> torch.Tensor:
        u = torch.rand(k, count, 2, generator=generator, dtype=dtype, device=device)
        return (2.0 * u - 1.0) * half_width

    pts = draw(n_worlds)
    if count == 0 or n_worlds == 0:
        return pts
    lower = torch.ones(count, count, dtype=torch.bool, device=device).tril(-1)  # [k, j]: j < k
    sep2 = separation.to(dtype=dtype, device=device) ** 2
    need = (sep2 > 0) & lower
    use_fixed = fixed is not None and fixed.shape[1] > 0 and fixed_separation > 0
    todo = torch.arange(n_worlds, device=device)  # worlds that may still hold a conflict
    for _ in range(MAX_ROUNDS):
        sub = pts[todo]
        diff = sub.unsqueeze(2) - sub.unsqueeze(1)
        bad = ((diff * diff).sum(-1) < sep2).logical_and_(need).any(-1)  # [w, count]
        if use_fixed:
            dfix = sub.unsqueeze(2) - fixed[todo].unsqueeze(1)
            bad |= ((dfix * dfix).sum(-1) < fixed_separation**2).any(-1)
        world_bad = bad.any(-1)
        if not bool(world_bad.any()):
            return pts
        todo, bad, sub = todo[world_bad], bad[world_bad], sub[world_bad]
        pts[todo] = torch.where(bad.unsqueeze(-1), draw(todo.numel()), sub)
    raise ConfigError(f"could not place {count} entities with the required separations in {MAX_ROUNDS} "
                      "rounds of rejection sampling; use fewer entities or smaller separations")


def sample_separated_sequential(n_worlds: int, count: int, half_width: float, separation: torch.Tensor,
                                generator: torch.Generator, dtype: torch.dtype, device: torch.device,
                                fixed: torch.Tensor | None = None, fixed_separation: float = 0.0) -> torch.Tensor:
    """Same contract as :func:`sample_separated`, by sequential placement on CPU (numba kernel)."""
    from spacemarl.envs.cpu_kernels import place_sequentially
    out = torch.zeros(n_worlds, count, 2, dtype=dtype)
    if count == 0 or n_worlds == 0:
        return out
    sep2 = (separation.to(dtype) ** 2).contiguous().numpy()
    fix = fixed.to(dtype).contiguous() if fixed is not None else torch.zeros(n_worlds, 0, 2, dtype=dtype)
    # Candidates per world: 1.5 per point + 4 at first (enough for almost every world at SPEC 1
    # densities); worlds that run out redraw with twice as many, up to 64 per point.
    n_cand, max_cand = count + count // 2 + 4, 64 * count
    todo: torch.Tensor | None = None  # None: every world
    for _ in range(MAX_ROUNDS):
        k = n_worlds if todo is None else todo.numel()
        pool = torch.rand(k, n_cand, 2, generator=generator, dtype=dtype)
        part = out if todo is None else torch.zeros(k, count, 2, dtype=dtype)
        failed = place_sequentially(pool.numpy(), float(half_width), sep2, (fix if todo is None else fix[todo]).numpy(),
                                    float(fixed_separation) ** 2, part.numpy())
        if todo is not None:
            out[todo] = part
        if not failed.any():
            return out.to(device)
        failed_t = torch.from_numpy(failed)
        todo = failed_t.nonzero().squeeze(-1) if todo is None else todo[failed_t]
        n_cand = min(2 * n_cand, max_cand)
    raise ConfigError(f"could not place {count} entities with the required separations by sequential placement "
                      f"({MAX_ROUNDS} redraws of up to {max_cand} candidates); use fewer entities or smaller "
                      "separations")
