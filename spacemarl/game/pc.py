"""Foster 2-D probability of collision (Foster & Estes 1992), vectorised over a batch.

Conventions (NASA CARA ``Pc2D_Foster``):

* relative position ``r = r2 - r1`` and velocity ``v = v2 - v1`` at the time of closest
  approach (TCA); the miss distance is ``|r1 - r2|``;
* encounter frame: ``y = v/|v|``, ``z = (r x v)/|r x v|``, ``x = y x z``; the combined
  position covariance ``C1 + C2`` is projected on the (x, z) encounter plane, where the
  miss vector is ``(|r|, 0)``;
* Pc is the integral of that 2-D Gaussian over the hard-body disk of radius ``hbr``.

Any consistent length unit works (Pc is dimensionless).

Numerics: in the principal axes of the 2x2 covariance, the integral over the axis with
the larger sigma is exact (erfc); the remaining 1-D integral uses fixed-node
Gauss-Legendre quadrature in ``x = hbr sin(phi)`` (removing the disk-edge square-root
singularity) over the window where the narrower Gaussian is not negligible. All cases
share the same nodes, so the whole batch is a handful of vectorised torch operations.
Accuracy: <= 1e-8 relative on the Alfano (2009) cases (see tests/game/test_pc.py).

CLI: ``python -m spacemarl.game.pc FILE.cdm [...] [--hbr M]`` prints, per CDM file, the
objects, TCA, miss distance, relative speed and Pc.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

__all__ = ["pc_foster", "pc_foster_encounter", "encounter_plane", "main"]

_N_NODES = 32
_WINDOW_SIGMAS = 6.5
_CHUNK = 8192
_GL_T, _GL_W = np.polynomial.legendre.leggauss(_N_NODES)
# x = c + w sin(psi), psi = (pi/2) t: the map's nodes and weights are case-independent.
_SIN = torch.from_numpy(np.sin(0.5 * np.pi * _GL_T))
_WCOS = torch.from_numpy(_GL_W * np.cos(0.5 * np.pi * _GL_T) * 0.5 * np.pi)


def _as_batch(x: np.ndarray | Sequence, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    k = len(shape_tail)
    if a.ndim < k or tuple(a.shape[a.ndim - k:]) != shape_tail:
        raise ValueError(f"{name} must have trailing shape {shape_tail}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def _position_cov(C: np.ndarray | Sequence, name: str) -> np.ndarray:
    a = np.asarray(C, dtype=np.float64)
    if a.ndim >= 2 and a.shape[-2:] == (6, 6):
        a = a[..., :3, :3]
    return _check_psd(_as_batch(a, (3, 3), name), name)


def _check_psd(C: np.ndarray, name: str, rtol: float = 1e-9) -> np.ndarray:
    """Check symmetric positive semi-definite (all principal minors >= 0, with tolerance)."""
    scale = np.max(np.abs(C), axis=(-2, -1), keepdims=True) + 1e-300
    if np.any(np.abs(C - np.swapaxes(C, -1, -2)) > rtol * scale * 1e3):
        raise ValueError(f"{name} is not symmetric")
    n = C.shape[-1]
    s = scale[..., 0, 0]
    tol = rtol * s
    bad = np.zeros(C.shape[:-2], dtype=bool)
    for i in range(n):
        bad |= C[..., i, i] < -tol
    if n >= 2:
        for i in range(n):
            for j in range(i + 1, n):
                m2 = C[..., i, i] * C[..., j, j] - C[..., i, j] * C[..., j, i]
                bad |= m2 < -tol * s
    if n == 3:
        bad |= np.linalg.det(C) < -tol * s * s
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0].tolist() if bad.ndim else []
        where = f" (first at batch index {idx})" if bad.ndim else ""
        raise ValueError(f"{name} is not positive semi-definite{where}")
    return C


def _check_hbr(hbr: float | np.ndarray) -> np.ndarray:
    h = np.asarray(hbr, dtype=np.float64)
    if not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise ValueError(f"hbr (hard-body radius) must be > 0 and finite, got {hbr!r}")
    return h


def encounter_plane(
    r1: np.ndarray, v1: np.ndarray, C1: np.ndarray, r2: np.ndarray, v2: np.ndarray, C2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project a conjunction on the encounter plane.

    Returns the miss vector ``[..., 2]`` (``(|r1 - r2|, 0)``) and the combined 2x2 position
    covariance ``[..., 2, 2]`` in the (x, z) encounter axes of the module docstring.
    """
    r1 = _as_batch(r1, (3,), "r1")
    r2 = _as_batch(r2, (3,), "r2")
    v1 = _as_batch(v1, (3,), "v1")
    v2 = _as_batch(v2, (3,), "v2")
    C = _position_cov(C1, "C1") + _position_cov(C2, "C2")
    r = r2 - r1
    v = v2 - v1
    vn = np.linalg.norm(v, axis=-1)
    rn = np.linalg.norm(r, axis=-1)
    scale_v = np.maximum(np.linalg.norm(v1, axis=-1), np.linalg.norm(v2, axis=-1))
    if np.any(vn <= 1e-14 * np.maximum(scale_v, 1e-300)):
        raise ValueError(
            "zero relative velocity (v1 == v2): the 2-D encounter plane, and so the Foster Pc, "
            "is undefined for identical or co-moving orbits"
        )
    y = v / vn[..., None]
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=-1)
    degenerate = hn <= 1e-12 * np.maximum(rn * vn, 1e-300)
    if np.any(degenerate):
        # r parallel to v (or r = 0): any unit vector normal to y spans the plane.
        trial = np.where(np.abs(y[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        alt = np.cross(y, trial)
        h = np.where(degenerate[..., None], alt, h)
        hn = np.linalg.norm(h, axis=-1)
    z = h / hn[..., None]
    x = np.cross(y, z)
    M = np.stack([x, z], axis=-2)  # [..., 2, 3]
    Cp = M @ C @ np.swapaxes(M, -1, -2)
    Cp = 0.5 * (Cp + np.swapaxes(Cp, -1, -2))
    miss = np.stack([rn, np.zeros_like(rn)], axis=-1)
    return miss, Cp


def _pc_kernel(xm: torch.Tensor, zm: torch.Tensor, sx: torch.Tensor, sz: torch.Tensor,
               R: torch.Tensor) -> torch.Tensor:
    """Pc for principal-axis inputs (|xm|, |zm| >= 0; 0 < sx <= sz); all shape [B].

    Integrates N(x; xm, sx) * P(|z| inside the chord at x) over the x-window where the
    narrow Gaussian matters, mapped by x = c + w sin(psi) so that a window end on the disk
    edge (the square-root singularity of the chord) becomes analytic in psi.
    """
    K = _WINDOW_SIGMAS
    lo = torch.maximum(torch.minimum(xm, R) - K * sx, -R)
    hi = torch.minimum(torch.maximum(xm, -R) + K * sx, R)
    c = (0.5 * (lo + hi))[:, None]
    w = (0.5 * (hi - lo))[:, None]
    ws = w * _SIN[None, :]
    x = c + ws
    Rc = R[:, None]
    h = torch.sqrt(torch.clamp(((Rc - c) - ws) * ((Rc + c) + ws), min=0.0))
    u = (x - xm[:, None]) * (1.0 / sx)[:, None]
    gauss = torch.exp(-0.5 * u * u)
    inv_s = (1.0 / (math.sqrt(2.0) * sz))[:, None]
    zc = zm[:, None]
    inner = torch.special.erfc((zc - h) * inv_s) - torch.special.erfc((zc + h) * inv_s)
    return (gauss * inner) @ _WCOS * (w[:, 0] / (2.0 * math.sqrt(2.0 * math.pi) * sx))


def _pc_encounter_arrays(miss: np.ndarray, cov: np.ndarray, hbr: np.ndarray) -> np.ndarray:
    batch = np.broadcast_shapes(miss.shape[:-1], cov.shape[:-2], hbr.shape)
    miss = np.broadcast_to(miss, batch + (2,)).reshape(-1, 2)
    cov = np.broadcast_to(cov, batch + (2, 2)).reshape(-1, 2, 2)
    R = np.broadcast_to(hbr, batch).reshape(-1)
    a, b, c = cov[:, 0, 0], 0.5 * (cov[:, 0, 1] + cov[:, 1, 0]), cov[:, 1, 1]
    half_tr = 0.5 * (a + c)
    rad = np.sqrt(0.25 * (a - c) ** 2 + b * b)
    lam_big = half_tr + rad
    lam_small = np.maximum(half_tr - rad, 0.0)
    theta = 0.5 * np.arctan2(2.0 * b, a - c)  # direction of the larger eigenvalue
    ct, st = np.cos(theta), np.sin(theta)
    mz = np.abs(ct * miss[:, 0] + st * miss[:, 1])  # along the wide axis
    mx = np.abs(-st * miss[:, 0] + ct * miss[:, 1])  # along the narrow axis
    sz = np.sqrt(lam_big)
    floor = 1e-12 * (sz + R)
    sx = np.maximum(np.sqrt(lam_small), floor)
    sz = np.maximum(sz, sx)
    with torch.no_grad():
        out = _pc_kernel(*(torch.from_numpy(np.ascontiguousarray(t)) for t in (mx, mz, sx, sz, R)))
    pc = np.clip(out.numpy(), 0.0, 1.0)
    return pc.reshape(batch)


def _ret(pc: np.ndarray) -> float | np.ndarray:
    return float(pc) if pc.ndim == 0 else pc


def pc_foster_encounter(miss_xy: np.ndarray | Sequence, cov_2x2: np.ndarray | Sequence,
                        hbr: float | np.ndarray) -> float | np.ndarray:
    """Foster Pc from an encounter-plane miss vector ``[..., 2]`` and covariance ``[..., 2, 2]``.

    ``hbr`` is the hard-body radius (scalar or ``[...]``), in the units of ``miss_xy``.
    Returns a float for unbatched inputs, else an array of the broadcast batch shape.
    """
    miss = _as_batch(miss_xy, (2,), "miss_xy")
    cov = _check_psd(_as_batch(cov_2x2, (2, 2), "cov_2x2"), "cov_2x2")
    return _ret(_pc_encounter_arrays(miss, cov, _check_hbr(hbr)))


def pc_foster(r1: np.ndarray | Sequence, v1: np.ndarray | Sequence, C1: np.ndarray | Sequence,
              r2: np.ndarray | Sequence, v2: np.ndarray | Sequence, C2: np.ndarray | Sequence,
              hbr: float | np.ndarray) -> float | np.ndarray:
    """Foster 2-D Pc from states at TCA and position covariances (3x3, or 6x6 whose
    position block is used), with hard-body radius ``hbr``. Batched over leading axes."""
    h = _check_hbr(hbr)
    miss, cov = encounter_plane(r1, v1, C1, r2, v2, C2)
    return _ret(_pc_encounter_arrays(miss, cov, h))


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: print objects, TCA, miss distance, relative speed and Pc for each CDM file."""
    from spacemarl.game.cdm import CDMError, read_cdm

    p = argparse.ArgumentParser(prog="python -m spacemarl.game.pc",
                                description="Foster 2-D Pc for CCSDS CDM (KVN) files")
    p.add_argument("files", nargs="+", type=Path, help="CDM files (KVN)")
    p.add_argument("--hbr", type=float, default=None,
                   help="hard-body radius in metres (default: the CDM's 'COMMENT HBR' line)")
    args = p.parse_args(argv)
    status = 0
    for f in args.files:
        try:
            cdm = read_cdm(f)
            hbr = args.hbr if args.hbr is not None else cdm.hbr_m
            if hbr is None:
                raise CDMError(f"{f}: no hard-body radius in the file; pass --hbr METRES")
            r1, v1, C1 = cdm.objects[0].eci_state_m()
            r2, v2, C2 = cdm.objects[1].eci_state_m()
            pc = pc_foster(r1, v1, C1, r2, v2, C2, hbr)
            o1, o2 = cdm.objects
            print(f"{f.name}")
            print(f"  objects        : {o1.designator} ({o1.name}) vs {o2.designator} ({o2.name})")
            print(f"  TCA            : {cdm.tca}")
            print(f"  miss distance  : {np.linalg.norm(r1 - r2):.6f} m")
            print(f"  relative speed : {np.linalg.norm(v1 - v2):.9f} m/s")
            print(f"  HBR            : {hbr:g} m")
            print(f"  Pc (Foster 2D) : {pc:.12e}")
        except (CDMError, ValueError, OSError) as e:
            print(f"{f}: error: {e}", file=sys.stderr)
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
