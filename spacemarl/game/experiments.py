"""Chapter-5 experiments: tables 5.3, 5.6 and 5.8 and figure 5.1.

Each function computes, writes its outputs (markdown, CSV, PNG; atomically) into
``out_dir`` and returns the printable table. Thesis values (thesis_values.json) are printed
beside ours and never used in the computation. CLI:
``python -m spacemarl.game.experiments NAME [--out DIR]``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

from spacemarl.utils.io import atomic_write

__all__ = ["table5_3", "table5_6", "table5_8", "fig5_1", "EXPERIMENTS", "main"]


def _thesis() -> dict:
    return json.loads(resources.files("spacemarl.game").joinpath("thesis_values.json").read_text())


def _write(out_dir: Path, name: str, data: str | bytes) -> Path:
    """Write ``data`` to out_dir/name atomically (temp file in the same folder, then
    os.replace)."""
    payload = data.encode() if isinstance(data, str) else data
    return atomic_write(Path(out_dir) / name, lambda tmp: Path(tmp).write_bytes(payload))


def _csv(rows: list[list]) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue()


def _markdown(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def table5_3(out_dir: Path) -> str:
    """Mixed-equilibrium move probability against the cost ratio F/G (thesis Table 5.3)."""
    from spacemarl.game.oneshot import (mixed_move_probability, solve_one_shot,
                                        symmetric_move_probability)

    G, pc, theta = 1.0, 1e-3, 1e-4  # both thresholds below the wait-wait Pc
    header = ["F/G", "ours: mixed p(move) %", "1 - G/F %", "thesis %", "flag"]
    rows = []
    for ratio, thesis_pct in _thesis()["table5_3"]["rows"]:
        p = symmetric_move_probability(solve_one_shot(pc, theta, theta, ratio * G, G))
        closed = mixed_move_probability(ratio * G, G)
        flag = "DISAGREES with thesis" if abs(100 * p - thesis_pct) > 1.0 else ""
        rows.append([f"{ratio:g}", f"{100 * p:.1f}", f"{100 * closed:.1f}", f"{thesis_pct}", flag])
    text = ("Table 5.3 - one-shot game, symmetric mixed Nash equilibrium (G = 1, F = ratio, "
            f"Pc(wait, wait) = {pc:g} > theta = {theta:g})\n" + _markdown(header, rows))
    _write(out_dir, "table5_3.md", text + "\n")
    _write(out_dir, "table5_3.csv", _csv([header] + rows))
    return text


def _hms(t: float) -> str:
    t = int(round(t))
    return f"{t // 3600}:{t % 3600 // 60:02d}:{t % 60:02d}"


def table5_6(out_dir: Path, duration_h: float = 12.0, n_runs: int = 20, seed: int = 0) -> str:
    """EKF tracking of a simulated LEO satellite by the Haystack radar (thesis Tables
    5.6-5.7): position at the end of each pass, error %, and Monte Carlo NEES."""
    from scipy.stats import chi2

    from spacemarl.game.ekf import default_q, leo_truth_state, simulate_tracking
    from spacemarl.game.orbit import ForceModel

    P0 = np.diag([1e-2] * 3 + [1e-8] * 3)  # 100 m, 0.1 m/s
    res = simulate_tracking(leo_truth_state(), P0, duration_h * 3600.0,
                            model=ForceModel("j2", drag=True), Q=default_q(1e-9),
                            n_runs=n_runs, seed=seed)
    idx = np.flatnonzero(res.measured)
    ends = idx[np.concatenate([np.diff(res.times[idx]) > 600, [True]])]
    nees = res.nees()
    lo, hi = chi2.ppf([0.025, 0.975], 6 * n_runs) / n_runs
    thesis = _thesis()
    t56, t57 = thesis["table5_6"]["rows"], thesis["table5_7"]["rows"]
    header = ["pass", "time (h:m:s)", "dT", "true position (km)", "EKF position (km)",
              "error %", f"mean NEES ({n_runs} runs)", "thesis time", "thesis dT",
              "thesis true (km)", "thesis EKF (km)", "thesis error %"]
    rows = []
    prev = 0.0
    for k, i in enumerate(ends):
        tr, es = res.truth[i, 0, :3], res.estimate[i, 0, :3]
        err = 100 * np.linalg.norm(tr - es) / np.linalg.norm(tr)
        th = t56[k] if k < len(t56) else None
        rows.append([k + 1, _hms(res.times[i]), _hms(res.times[i] - prev),
                     "[" + ", ".join(f"{c:.2f}" for c in tr) + "]",
                     "[" + ", ".join(f"{c:.2f}" for c in es) + "]", f"{err:.4f}",
                     f"{nees[i].mean():.2f}",
                     *([th[0], th[1], str(th[2]), str(th[3])] if th else ["", "", "", ""]),
                     f"{t57[k][1]}" if k < len(t57) else ""])
        prev = res.times[i]
    e_all = np.linalg.norm(res.truth[..., :3] - res.estimate[..., :3], axis=-1)
    rel = e_all / np.linalg.norm(res.truth[..., :3], axis=-1)
    m = nees[idx].mean(1)
    text = (f"Table 5.6/5.7 - EKF (J2 + drag, Haystack radar) on our simulated truth "
            f"(a = 7200 km, e = 0.001, i = 60 deg), {duration_h:g} h, {len(ends)} passes\n"
            + _markdown(header, rows)
            + f"\nMonte Carlo ({n_runs} runs): mean NEES over update epochs {m.mean():.2f} "
            f"(dof 6); {100 * np.mean((m > lo) & (m < hi)):.0f}% of epochs inside the 95% "
            f"chi-square band [{lo:.2f}, {hi:.2f}]; max position error "
            f"{100 * rel.max():.4f}% (thesis: < 1%).")
    _write(out_dir, "table5_6.md", text + "\n")
    _write(out_dir, "table5_6.csv", _csv([header] + rows))
    return text


def table5_8(out_dir: Path) -> str:
    """Recommended strategies of the repeated game for n = 2, 3, 4 (thesis Table 5.8),
    and the time of the n = 30 game including covariance propagation."""
    from spacemarl.game.conjunction import ConjunctionScenario, pc_table
    from spacemarl.game.repeated import GameParams, describe, solve_exact

    sc = ConjunctionScenario()
    params = GameParams()
    header = ["n", "interval (h)", "Pc(wait, wait) per round", "theta_1 per round",
              "ours (row: best for sat 1)", "ours (column rule)", "thesis"]
    rows = []
    for n, dt_h, thesis in _thesis()["table5_8"]["rows"]:
        tab = pc_table(sc, int(n), dt_h * 3600.0)
        pcs = ", ".join(f"{p:.2e}" for p in tab["pc"][:, 0])
        ths = ", ".join(f"{params.theta(0, t):.1e}" for t in range(1, int(n) + 1))
        rows.append([n, dt_h, pcs, ths, describe(solve_exact(tab["pc"], params, "row")),
                     describe(solve_exact(tab["pc"], params, "column")), thesis])
    t0 = time.perf_counter()
    tab30 = pc_table(sc, 30, 6 * 3600.0 / 30)
    sol30 = solve_exact(tab30["pc"], params, "row")
    t30 = time.perf_counter() - t0
    text = (f"Table 5.8 - repeated game (TCA at {sc.t_tca / 3600:g} h, miss {1e3 * sc.miss_km:g} m, "
            f"HBR {1e3 * sc.hbr_km:g} m, manoeuvre +{sc.delta_miss_km:g} km; G_max = "
            f"{params.G_max:g}, kappa = {params.kappa:g}, F = {params.F:g}, theta0 = "
            f"{params.theta0[0]:g}, beta = {params.beta:g})\n" + _markdown(header, rows)
            + f"\nn = 30 (12-min rounds): {describe(sol30)}; solved in {t30:.2f} s including "
            "EKF tracking and covariance propagation.")
    _write(out_dir, "table5_8.md", text + "\n")
    _write(out_dir, "table5_8.csv", _csv([header] + rows))
    return text


def fig5_1(out_dir: Path, n_points: int = 600, seed: int = 0) -> str:
    """Equilibrium strategy over fuel cost G, terminal cost H (= F) and risk threshold
    theta (thesis Figure 5.1), for the Pc(wait, wait) of Alfano case 5."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spacemarl.game.oneshot import solve_one_shot, symmetric_move_probability
    from spacemarl.game.pc import pc_foster

    case = json.loads(resources.files("spacemarl.data").joinpath("pc_alfano2009.json")
                      .read_text())[4]
    pc = pc_foster(case["r1"], case["v1"], case["C1"], case["r2"], case["v2"], case["C2"],
                   case["HBR"])
    rng = np.random.default_rng(seed)
    G = rng.uniform(0.1, 10, n_points)
    H = rng.uniform(0.1, 10, n_points)
    theta = 10 ** rng.uniform(-3, -0.3, n_points)
    p = np.array([symmetric_move_probability(solve_one_shot(pc, th, th, h, g))
                  for g, h, th in zip(G, H, theta)])
    move = p > 0
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    pairs = [(G, H, "G (fuel cost)", "H (terminal cost)"),
             (G, theta, "G (fuel cost)", "risk threshold theta"),
             (H, theta, "H (terminal cost)", "risk threshold theta")]
    for ax, (x, y, xl, yl) in zip(axes, pairs):
        ax.scatter(x[~move], y[~move], marker="^", c="tab:blue", s=14, label="wait")
        ax.scatter(x[move], y[move], marker="o", c="tab:orange", s=14,
                   label="move (p > 0, symmetric equilibrium)")
        if y is theta:
            ax.axhline(pc, color="red", label=f"Pc(wait, wait) = {pc:.3g}")
            ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[1].legend(loc="lower right", fontsize=8)
    fig.suptitle("One-shot game: symmetric Nash strategy over G, H and theta")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = _write(out_dir, "fig5_1.png", buf.getvalue())
    above = theta < pc
    text = (f"Figure 5.1 - {n_points} random (G, H, theta); Pc(wait, wait) = {pc:.4g} "
            f"(Alfano case 5). Move with p > 0: {np.mean(move[above]) * 100:.0f}% of points "
            f"with theta < Pc (all of them with H > G: "
            f"{bool(np.all(move[above & (H > G)]))}), {np.mean(move[~above]) * 100:.0f}% "
            f"with theta >= Pc. Written {path.name}.")
    _write(out_dir, "fig5_1.md", text + "\n")
    _write(out_dir, "fig5_1.csv", _csv([["G", "H", "theta", "p_move"]]
                                       + [[f"{g:.6g}", f"{h:.6g}", f"{th:.6g}", f"{q:.6g}"]
                                          for g, h, th, q in zip(G, H, theta, p)]))
    return text


EXPERIMENTS = {"table5_3": table5_3, "table5_6": table5_6, "table5_8": table5_8,
               "fig5_1": fig5_1}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m spacemarl.game.experiments",
                                description="Chapter-5 game experiments")
    p.add_argument("name", choices=sorted(EXPERIMENTS))
    p.add_argument("--out", type=Path, default=None, help="output folder (default outputs/NAME)")
    args = p.parse_args(argv)
    out = args.out if args.out is not None else Path("outputs") / args.name
    print(EXPERIMENTS[args.name](out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
