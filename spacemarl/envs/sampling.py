"""Rejection sampling of reset positions with minimum separations (SPEC 1).

``sample_separated`` is the one reset sampler of both backends and every device: sequential
placement (point k is uniform on the part of the square that keeps its separations from points
0..k-1 and from the fixed points), in a compiled kernel vectorised over worlds
(``cpu_kernels.place_sequentially``). Candidates come from a CPU torch generator and the
placement runs on CPU in float32 or float64; the result then moves to the requested device, so a
seed gives the same scenarios on the numba and torch backends and on any device.
"""
from __future__ import annotations

import math

import torch

from spacemarl.errors import ConfigError

MAX_ROUNDS = 1000
PACKING_DENSITY = math.pi / (2.0 * math.sqrt(3.0))  # hexagonal packing, the densest in the plane
# A point rejected this many times in a row has (almost surely) no room left: its world starts over.
MAX_TRIES_PER_POINT = 4096
PLACEMENT_DTYPES = (torch.float32, torch.float64)  # what the placement kernel runs in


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


def placement_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype reset positions are drawn and placed in: ``dtype`` itself, or float64 for others."""
    return dtype if dtype in PLACEMENT_DTYPES else torch.float64


def sample_separated(n_worlds: int, count: int, half_width: float, separation: torch.Tensor,
                     generator: torch.Generator, dtype: torch.dtype, device: torch.device | str = "cpu",
                     fixed: torch.Tensor | None = None, fixed_separation: float = 0.0) -> torch.Tensor:
    """Draw [n_worlds, count, 2] points in U(-half_width, half_width)^2 by sequential placement.

    ``separation`` [count, count]: minimum distance required between points i and j (0: none).
    ``fixed`` [n_worlds, F, 2]: points already placed that every new point must keep
    ``fixed_separation`` from. ``generator`` must be a CPU generator: each world's candidates are
    consecutive U(0, 1) pairs from it (in pools over all unfinished worlds), whatever the device.
    """
    from spacemarl.envs.cpu_kernels import place_sequentially
    if generator.device.type != "cpu":
        raise ValueError(f"sample_separated needs a CPU generator, got one on {generator.device}; valid: "
                         "torch.Generator() (the placement runs on CPU for every device)")
    work = placement_dtype(dtype)
    out = torch.zeros(n_worlds, count, 2, dtype=work)
    if count == 0 or n_worlds == 0:
        return out.to(dtype=dtype, device=device)
    sep2 = (separation.detach().to("cpu", work) ** 2).contiguous().numpy()
    fix = (fixed.detach().to("cpu", work).contiguous() if fixed is not None
           else torch.zeros(n_worlds, 0, 2, dtype=work))
    fix2 = float(fixed_separation) ** 2
    placed = torch.zeros(n_worlds, dtype=torch.int64)
    tries = torch.zeros(n_worlds, dtype=torch.int64)
    # Candidates per world: 1.5 per point + 4 at first (enough for almost every world at SPEC 1
    # densities); unfinished worlds continue with pools twice as large, up to 64 per point.
    n_cand, max_cand = count + count // 2 + 4, 64 * count
    todo: torch.Tensor | None = None  # None: every world
    for _ in range(MAX_ROUNDS):
        k = n_worlds if todo is None else todo.numel()
        pool = torch.rand(k, n_cand, 2, generator=generator, dtype=work)
        if todo is None:
            left = place_sequentially(pool.numpy(), float(half_width), sep2, fix.numpy(), fix2, out.numpy(),
                                      placed.numpy(), tries.numpy(), MAX_TRIES_PER_POINT)
        else:
            part, part_placed, part_tries = out[todo], placed[todo], tries[todo]
            left = place_sequentially(pool.numpy(), float(half_width), sep2, fix[todo].numpy(), fix2,
                                      part.numpy(), part_placed.numpy(), part_tries.numpy(), MAX_TRIES_PER_POINT)
            out[todo], placed[todo], tries[todo] = part, part_placed, part_tries
        if left == 0:
            return out.to(dtype=dtype, device=device)
        todo = (placed < count).nonzero().squeeze(-1)
        n_cand = min(2 * n_cand, max_cand)
    raise ConfigError(f"could not place {count} entities with the required separations by sequential placement "
                      f"({MAX_ROUNDS} pools of up to {max_cand} candidates per world); use fewer entities or "
                      "smaller separations")
