"""Foster 2-D probability of collision (Foster & Estes 1992), vectorised over a batch.

Conventions (NASA CARA ``Pc2D_Foster``):

* relative position ``r = r2 - r1`` and velocity ``v = v2 - v1`` at the time of closest
  approach (TCA); the miss distance is ``|r1 - r2|``;
* encounter frame: ``y = v/|v|``, ``z = (r x v)/|r x v|``, ``x = y x z``; the combined
  position covariance ``C1 + C2`` is projected on the (x, z) encounter plane, where the
  miss vector is ``(|r|, 0)``;
* Pc is the integral of that 2-D Gaussian over the hard-body disk of radius ``hbr``;
  ``hbr = 0`` gives Pc = 0 and ``hbr = inf`` gives Pc = 1 (as CARA's PcCircle unit test);
  a negative or NaN ``hbr`` is an error.

Any consistent length unit works (Pc is dimensionless).

Numerics: in the principal axes of the 2x2 covariance, the integral along the axis with
the larger sigma is exact (erfc); the remaining 1-D integral uses fixed-node quadrature:
Gauss-Hermite when the +-6 sigma window of the narrow Gaussian lies inside the disk, else
Gauss-Legendre in ``x = c + w sin(psi)`` over that window clipped to the disk (which makes
the chord's square-root edge analytic). The batch loop is a parallel numba kernel.

Accuracy, measured against independent quadrature (tests/game/test_pc.py): relative error
<= 1e-9 on the Alfano (2009) cases (worst 4.7e-10, case 8). On random geometries (sigmas
0.01 to 30 hard-body radii, axis ratios up to 1000): absolute error <= 3e-8 (worst of 15,000:
2.8e-8); relative error <= 1e-7 for 99 % of them and <= 2e-6 where Pc >= 1e-6. Where the Pc
is tail-dominated (the miss several sigma outside the disk along both axes) the +-6 sigma
window cuts mass off and a small Pc can be off by ~1e-4 relative (2.2e-4 at Pc = 1.7e-7).

CLI: ``python -m spacemarl.game.pc FILE.cdm [...] [--hbr M]`` prints, per CDM file, the
objects, TCA, miss distance, relative speed and Pc.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Sequence

import numba
import numpy as np

from spacemarl.utils.jit import njit_cached

__all__ = ["pc_foster", "pc_foster_encounter", "encounter_plane", "main"]

_N_EDGE = 32  # Gauss-Legendre nodes, windows that reach the disk edge
_N_INSIDE = 16  # Gauss-Hermite nodes, windows inside the disk
_K = 6.0  # half-width of the narrow-axis window, in sigmas
_GL_T, _GL_W = np.polynomial.legendre.leggauss(_N_EDGE)
_SIN = np.sin(0.5 * np.pi * _GL_T)  # x = c + w sin(psi), psi = (pi/2) t
_WCOS = _GL_W * np.cos(0.5 * np.pi * _GL_T) * 0.5 * np.pi
_GH_T, _GH_WT = np.polynomial.hermite_e.hermegauss(_N_INSIDE)  # weight exp(-u^2 / 2)
_GH_W = _GH_WT / (2.0 * np.sqrt(2.0 * np.pi))
_SQRT2 = math.sqrt(2.0)
_SQRT2PI = math.sqrt(2.0 * math.pi)

_CODE_MSG = {
    1: "C1 is not symmetric positive semi-definite",
    2: "C2 is not symmetric positive semi-definite",
    3: ("zero relative velocity (v1 == v2): the 2-D encounter plane, and so the Foster Pc, "
        "is undefined for identical or co-moving orbits"),
    4: "cov_2x2 is not symmetric positive semi-definite",
}

_jit = njit_cached(fastmath=False, error_model="numpy")


@_jit
def _pc_principal(xm: float, zm: float, sx: float, sz: float, R: float) -> float:
    """Pc for principal-axis inputs (xm, zm >= 0; 0 < sx <= sz)."""
    inv_s = 1.0 / (_SQRT2 * sz)
    total = 0.0
    if xm + _K * sx <= R:
        for k in range(_N_INSIDE):
            x = xm + sx * _GH_T[k]
            hh = (R - x) * (R + x)
            h = math.sqrt(hh) if hh > 0.0 else 0.0
            total += _GH_W[k] * (math.erfc((zm - h) * inv_s) - math.erfc((zm + h) * inv_s))
        return total
    lo = max(min(xm, R) - _K * sx, -R)
    hi = min(max(xm, -R) + _K * sx, R)
    c = 0.5 * (lo + hi)
    w = 0.5 * (hi - lo)
    for k in range(_N_EDGE):
        ws = w * _SIN[k]
        hh = ((R - c) - ws) * ((R + c) + ws)
        h = math.sqrt(hh) if hh > 0.0 else 0.0
        u = (c + ws - xm) / sx
        total += _WCOS[k] * math.exp(-0.5 * u * u) * (
            math.erfc((zm - h) * inv_s) - math.erfc((zm + h) * inv_s))
    return total * w / (2.0 * _SQRT2PI * sx)


@_jit
def _pc_plane(mx0: float, mz0: float, a: float, b: float, c: float, R: float) -> float:
    """Pc for miss (mx0, mz0) and 2x2 covariance [[a, b], [b, c]]; R in [0, inf]."""
    if R <= 0.0:  # a point has no area
        return 0.0
    if math.isinf(R):  # the disk is the whole plane
        return 1.0
    half_tr = 0.5 * (a + c)
    rad = math.sqrt(0.25 * (a - c) ** 2 + b * b)
    lam_big = half_tr + rad
    lam_small = max(half_tr - rad, 0.0)
    theta = 0.5 * math.atan2(2.0 * b, a - c)  # direction of the larger eigenvalue
    ct, st = math.cos(theta), math.sin(theta)
    mz = abs(ct * mx0 + st * mz0)  # along the wide axis
    mx = abs(ct * mz0 - st * mx0)  # along the narrow axis
    sz = math.sqrt(lam_big)
    sx = max(math.sqrt(lam_small), 1e-12 * (sz + R))
    sz = max(sz, sx)
    return min(max(_pc_principal(mx, mz, sx, sz, R), 0.0), 1.0)


@_jit
def _psd3_bad(C: np.ndarray) -> bool:
    s = 1e-300
    for i in range(3):
        for j in range(3):
            s = max(s, abs(C[i, j]))
    tol = 1e-9 * s
    if (abs(C[0, 1] - C[1, 0]) > 1e-6 * s or abs(C[0, 2] - C[2, 0]) > 1e-6 * s
            or abs(C[1, 2] - C[2, 1]) > 1e-6 * s):
        return True
    a, b, c, e, f, i = C[0, 0], C[0, 1], C[0, 2], C[1, 1], C[1, 2], C[2, 2]
    if min(a, e, i) < -tol:
        return True
    if min(a * e - b * b, a * i - c * c, e * i - f * f) < -tol * s:
        return True
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    return det < -tol * s * s


@_jit
def _encounter(r: np.ndarray, v: np.ndarray, C: np.ndarray) -> tuple:
    """Miss |r| and encounter-plane covariance (cxx, cxz, czz) for relative r, v and C."""
    vn = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    rn = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    y = v / vn
    h = np.cross(r, v)
    hn = math.sqrt(h[0] ** 2 + h[1] ** 2 + h[2] ** 2)
    if hn <= 1e-12 * rn * vn:  # r parallel to v, or r = 0: any normal to y spans the plane
        trial = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        h = np.cross(y, trial)
        hn = math.sqrt(h[0] ** 2 + h[1] ** 2 + h[2] ** 2)
    z = h / hn
    x = np.cross(y, z)
    cx = C @ x
    cz = C @ z
    return rn, x @ cx, z @ cx, z @ cz


@njit_cached(parallel=True)
def _pc_states_batch(r1, v1, C1, r2, v2, C2, R, out, code):
    for n in numba.prange(R.shape[0]):
        if _psd3_bad(C1[n]):
            code[n] = 1
            continue
        if _psd3_bad(C2[n]):
            code[n] = 2
            continue
        v = v2[n] - v1[n]
        vs = max(np.max(np.abs(v1[n])), np.max(np.abs(v2[n])))
        if np.max(np.abs(v)) <= 1e-14 * vs:
            code[n] = 3
            continue
        rn, a, b, c = _encounter(r2[n] - r1[n], v, C1[n] + C2[n])
        out[n] = _pc_plane(rn, 0.0, a, b, c, R[n])


@njit_cached(parallel=True)
def _pc_encounter_batch(miss, cov, R, out, code):
    for n in numba.prange(R.shape[0]):
        a, b1, b2, c = cov[n, 0, 0], cov[n, 0, 1], cov[n, 1, 0], cov[n, 1, 1]
        s = max(abs(a), abs(b1), abs(b2), abs(c), 1e-300)
        b = 0.5 * (b1 + b2)
        if abs(b1 - b2) > 1e-6 * s or min(a, c) < -1e-9 * s or a * c - b * b < -1e-9 * s * s:
            code[n] = 4
            continue
        out[n] = _pc_plane(miss[n, 0], miss[n, 1], max(a, 0.0), b, max(c, 0.0), R[n])


def _as_batch(x: np.ndarray | Sequence, tail: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    k = len(tail)
    if a.ndim < k or tuple(a.shape[a.ndim - k:]) != tail:
        raise ValueError(f"{name} must have trailing shape {tail}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def _position_block(C: np.ndarray | Sequence, name: str) -> np.ndarray:
    a = np.asarray(C, dtype=np.float64)
    if a.ndim >= 2 and a.shape[-2:] == (6, 6):
        a = a[..., :3, :3]
    return _as_batch(a, (3, 3), name)


def _check_hbr(hbr: float | np.ndarray) -> np.ndarray:
    """Hard-body radii as a float array; each must lie in [0, inf] (NaN and negatives raise)."""
    h = np.asarray(hbr, dtype=np.float64)
    bad = ~(h >= 0)  # catches NaN as well as negatives
    if np.any(bad):
        where = ("" if h.ndim == 0 else
                 " at hbr[" + ", ".join(str(int(i)) for i in np.argwhere(bad)[0]) + "]")
        raise ValueError(f"hbr (hard-body radius) must be in [0, inf] (0 gives Pc = 0, inf gives "
                         f"Pc = 1), got {float(h[bad].flat[0])!r}{where}")
    return h


def _flat(a: np.ndarray, batch: tuple[int, ...], tail: tuple[int, ...]) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(a, batch + tail).reshape((-1,) + tail))


def _raise_code(code: np.ndarray) -> None:
    bad = np.flatnonzero(code)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{_CODE_MSG[int(code[i])]} (batch index {i})")


def _ret(pc: np.ndarray, batch: tuple[int, ...]) -> float | np.ndarray:
    pc = pc.reshape(batch)
    return float(pc) if pc.ndim == 0 else pc


def _states(r1, v1, C1, r2, v2, C2, hbr):
    parts = [_as_batch(r1, (3,), "r1"), _as_batch(v1, (3,), "v1"), _position_block(C1, "C1"),
             _as_batch(r2, (3,), "r2"), _as_batch(v2, (3,), "v2"), _position_block(C2, "C2")]
    h = _check_hbr(hbr)
    batch = np.broadcast_shapes(*(p.shape[:-1] for p in parts[::3]),
                                *(p.shape[:-1] for p in (parts[1], parts[4])),
                                *(p.shape[:-2] for p in (parts[2], parts[5])), h.shape)
    tails = [(3,), (3,), (3, 3)] * 2
    return [_flat(p, batch, t) for p, t in zip(parts, tails)], _flat(h, batch, ()), batch


def pc_foster(r1: np.ndarray | Sequence, v1: np.ndarray | Sequence, C1: np.ndarray | Sequence,
              r2: np.ndarray | Sequence, v2: np.ndarray | Sequence, C2: np.ndarray | Sequence,
              hbr: float | np.ndarray) -> float | np.ndarray:
    """Foster 2-D Pc from states at TCA and position covariances (3x3, or 6x6 whose
    position block is used), with hard-body radius ``hbr`` in [0, inf] (0 gives Pc = 0, inf
    gives 1). Batched over leading axes; returns a float for unbatched inputs, else an array."""
    arrs, R, batch = _states(r1, v1, C1, r2, v2, C2, hbr)
    out = np.zeros(R.shape[0])
    code = np.zeros(R.shape[0], dtype=np.int8)
    _pc_states_batch(*arrs, R, out, code)
    _raise_code(code)
    return _ret(out, batch)


def pc_foster_encounter(miss_xy: np.ndarray | Sequence, cov_2x2: np.ndarray | Sequence,
                        hbr: float | np.ndarray) -> float | np.ndarray:
    """Foster Pc from an encounter-plane miss vector ``[..., 2]`` and covariance ``[..., 2, 2]``.

    ``hbr`` is the hard-body radius (scalar or ``[...]``), in the units of ``miss_xy``, in
    [0, inf] (0 gives Pc = 0, inf gives 1).
    Returns a float for unbatched inputs, else an array of the broadcast batch shape.
    """
    miss = _as_batch(miss_xy, (2,), "miss_xy")
    cov = _as_batch(cov_2x2, (2, 2), "cov_2x2")
    h = _check_hbr(hbr)
    batch = np.broadcast_shapes(miss.shape[:-1], cov.shape[:-2], h.shape)
    R = _flat(h, batch, ())
    out = np.zeros(R.shape[0])
    code = np.zeros(R.shape[0], dtype=np.int8)
    _pc_encounter_batch(_flat(miss, batch, (2,)), _flat(cov, batch, (2, 2)), R, out, code)
    _raise_code(code)
    return _ret(out, batch)


def encounter_plane(r1: np.ndarray | Sequence, v1: np.ndarray | Sequence,
                    C1: np.ndarray | Sequence, r2: np.ndarray | Sequence,
                    v2: np.ndarray | Sequence, C2: np.ndarray | Sequence
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Project one conjunction on the encounter plane: the miss vector ``(|r1 - r2|, 0)``
    and the combined 2x2 position covariance, in the axes of the module docstring."""
    (r1, v1, C1, r2, v2, C2), _, batch = _states(r1, v1, C1, r2, v2, C2, 1.0)
    if batch != ():
        raise ValueError("encounter_plane takes a single conjunction (no batch axes)")
    out = np.zeros(1)
    code = np.zeros(1, dtype=np.int8)
    _pc_states_batch(r1, v1, C1, r2, v2, C2, np.ones(1), out, code)
    _raise_code(code)
    rn, a, b, c = _encounter(r2[0] - r1[0], v2[0] - v1[0], C1[0] + C2[0])
    return np.array([rn, 0.0]), np.array([[a, b], [b, c]])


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
            o1, o2 = cdm.objects
            r1, v1, C1 = o1.eci_state_m()
            r2, v2, C2 = o2.eci_state_m()
            pc = pc_foster(r1, v1, C1, r2, v2, C2, hbr)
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
