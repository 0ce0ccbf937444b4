"""Exact discrete-time relative dynamics (SPEC 2), in core units.

Every model here is linear in the state s = (x, y, vx, vy) and the input acceleration u:
    s[k+1] = s[k] @ Phi^T + u[k] @ Gamma^T
For ``cw`` and ``cw_j2`` (Clohessy-Wiltshire / Schweighart-Sedwick) Phi and Gamma come from one
matrix exponential of the augmented matrix [[A, B], [0, 0]] * dt (zero-order-hold input), so the
step is exact for piecewise-constant thrust. ``ground`` is the MPE double integrator with damping,
whose semi-implicit Euler update (v <- (1-d) v + u dt; p <- p + v dt) is also linear.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class LinearStep:
    """Phi [4, 4] and Gamma [4, 2] of one step, float64."""

    phi: torch.Tensor
    gamma: torch.Tensor


def relative_orbit_matrices(n: float, c: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Continuous-time (A, B) of the in-plane Schweighart-Sedwick equations (c = 1: Clohessy-Wiltshire).

    x'' = (5c^2 - 2) n^2 x + 2 n c y' + u_x ;  y'' = -2 n c x' + u_y.
    """
    a = torch.zeros(4, 4, dtype=torch.float64)
    a[0, 2] = a[1, 3] = 1.0
    a[2, 0] = (5.0 * c * c - 2.0) * n * n
    a[2, 3] = 2.0 * n * c
    a[3, 2] = -2.0 * n * c
    b = torch.zeros(4, 2, dtype=torch.float64)
    b[2, 0] = b[3, 1] = 1.0
    return a, b


def zoh_discretise(a: torch.Tensor, b: torch.Tensor, dt: float) -> LinearStep:
    """Exact zero-order-hold discretisation: expm([[A, B], [0, 0]] dt) = [[Phi, Gamma], [0, I]]."""
    ns, ni = b.shape
    m = torch.zeros(ns + ni, ns + ni, dtype=torch.float64)
    m[:ns, :ns] = a * dt
    m[:ns, ns:] = b * dt
    e = torch.linalg.matrix_exp(m)
    return LinearStep(phi=e[:ns, :ns].clone(), gamma=e[:ns, ns:].clone())


def orbit_step(n: float, c: float, dt: float) -> LinearStep:
    """One exact step of the (J2-perturbed) Clohessy-Wiltshire model."""
    return zoh_discretise(*relative_orbit_matrices(n, c), dt)


def ground_step(damping: float, dt: float) -> LinearStep:
    """MPE double integrator: v' = (1 - d) v + u dt ; p' = p + v' dt."""
    keep = 1.0 - damping
    eye = torch.eye(2, dtype=torch.float64)
    phi = torch.zeros(4, 4, dtype=torch.float64)
    phi[:2, :2] = eye
    phi[:2, 2:] = keep * dt * eye
    phi[2:, 2:] = keep * eye
    gamma = torch.cat([dt * dt * eye, dt * eye])
    return LinearStep(phi=phi, gamma=gamma)


def cw_closed_form(state0: torch.Tensor, n: float, t: torch.Tensor | float,
                   accel: torch.Tensor | None = None) -> torch.Tensor:
    """Closed-form in-plane Clohessy-Wiltshire solution (an independent reference for tests).

    ``state0`` [..., 4] = (x, y, vx, vy), constant acceleration ``accel`` [..., 2] held over t.
    """
    x0, y0, vx0, vy0 = state0.unbind(-1)
    t = torch.as_tensor(t, dtype=state0.dtype)
    s, c = torch.sin(n * t), torch.cos(n * t)
    x = (4 - 3 * c) * x0 + s / n * vx0 + 2 / n * (1 - c) * vy0
    y = 6 * (s - n * t) * x0 + y0 - 2 / n * (1 - c) * vx0 + (4 * s - 3 * n * t) / n * vy0
    vx = 3 * n * s * x0 + c * vx0 + 2 * s * vy0
    vy = -6 * n * (1 - c) * x0 - 2 * s * vx0 + (4 * c - 3) * vy0
    if accel is not None:
        ax, ay = accel.unbind(-1)
        nt = n * t
        x = x + ax / n**2 * (1 - c) + ay * 2 / n**2 * (nt - s)
        y = y + ax * 2 / n**2 * (s - nt) + ay / n**2 * (4 * (1 - c) - 1.5 * nt * nt)
        vx = vx + ax / n * s + ay * 2 / n * (1 - c)
        vy = vy + ax * 2 / n * (c - 1) + ay / n * (4 * s - 3 * nt)
    return torch.stack([x, y, vx, vy], dim=-1)
