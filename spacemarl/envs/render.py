"""Episode rendering: Hill-frame trajectories, goals, obstacles, sensing radius and graph edges."""
from __future__ import annotations

from pathlib import Path

import torch

from spacemarl.utils.io import atomic_write


def render_trajectory(path: str, traj: torch.Tensor, edges: torch.Tensor, n_agents: int, n_landmarks: int,
                      sensing_radius_km: float, body_radius_km: float, goals_km: torch.Tensor,
                      title: str = "") -> str:
    """Draw ``traj`` [T, E, 2] km (agents, landmarks, obstacles) and ``edges`` [T, N, E] to ``path``.

    A ``.gif`` path gets one frame per step; any other suffix a single PNG of the whole episode.
    The file is written atomically.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    out = Path(path)
    n, g = n_agents, n_landmarks
    colors = plt.get_cmap("tab10")
    lim = float(traj.abs().max()) * 1.1 + sensing_radius_km * 0.2

    def draw(ax, upto: int) -> None:
        ax.clear()
        p = traj[upto]
        for i in range(n):
            ax.plot(traj[: upto + 1, i, 0], traj[: upto + 1, i, 1], "-", color=colors(i % 10), lw=1.2)
            ax.add_patch(Circle(p[i].tolist(), sensing_radius_km, fill=False, ls=":", color=colors(i % 10), lw=0.6))
            ax.add_patch(Circle(p[i].tolist(), body_radius_km, color=colors(i % 10)))
        for j in range(n, n + g):
            ax.plot(*p[j].tolist(), marker="*", ms=12, color="gold", mec="k")
        ax.plot(goals_km[:, 0], goals_km[:, 1], "x", color="green", ms=7, label="goals")
        for j in range(n + g, traj.shape[1]):
            ax.add_patch(Circle(p[j].tolist(), body_radius_km, color="dimgray"))
        dst, src = edges[upto].nonzero(as_tuple=True)
        for i, j in zip(dst.tolist(), src.tolist()):
            ax.plot([p[j, 0], p[i, 0]], [p[j, 1], p[i, 1]], "-", color="tab:blue", alpha=0.35, lw=0.8)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("x radial [km]")
        ax.set_ylabel("y along-track [km]")
        ax.set_title(f"{title}  step {upto}/{traj.shape[0] - 1}")

    def write(tmp: str) -> None:
        if out.suffix.lower() == ".gif":
            from matplotlib.animation import FuncAnimation, PillowWriter
            anim = FuncAnimation(fig, lambda k: draw(ax, k), frames=traj.shape[0])
            anim.save(tmp, writer=PillowWriter(fps=5))
        else:
            draw(ax, traj.shape[0] - 1)
            fig.savefig(tmp, dpi=110, bbox_inches="tight", format=out.suffix.lstrip(".") or "png")

    fig, ax = plt.subplots(figsize=(6, 6))
    try:
        atomic_write(out, write, suffix=out.suffix)
    finally:
        plt.close(fig)
    return str(out)
