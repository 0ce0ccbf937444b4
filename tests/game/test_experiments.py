"""Chapter-5 experiment functions: outputs written, thesis values printed beside ours."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from spacemarl.game import conjunction, experiments
from spacemarl.game.conjunction import round_times
from spacemarl.game.repeated import GameParams, solve_brute_force, solve_exact


def test_table5_3_flags_the_4_8_row(tmp_path):
    text = experiments.table5_3(tmp_path)
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| ")}
    assert "79.2" in rows["4.8"] and "DISAGREES" in rows["4.8"]
    assert "DISAGREES" not in rows["2"] and "50.0" in rows["2"]
    assert (tmp_path / "table5_3.md").read_text().strip() == text
    assert (tmp_path / "table5_3.csv").exists()
    assert not list(tmp_path.glob(".*tmp"))


def test_fig5_1_writes_png(tmp_path):
    text = experiments.fig5_1(tmp_path, n_points=40)
    png = (tmp_path / "fig5_1.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert "0% with theta >= Pc" in text  # never move when the risk is acceptable


def _hand_solved_tree(pc: np.ndarray, params: GameParams) -> dict:
    """Subgame-perfect equilibria of the repeated game, solved by hand for Pc tables in which
    waiting is over both thresholds in every round and one manoeuvre clears the risk:
    pc[t, 0] > theta_i[t] >= pc[t, 1], pc[t, 2], with F > G_max.

    * After anyone has moved no risk cost is left, so nobody moves again: value (0, 0).
    * In state (nobody moved) at round t, with continuation V = value of round t + 1 in that
      state (V = (0, 0) after round n), the stage game is
      (move, move) = (-G_t, -G_t), (move, wait) = (-G_t, 0), (wait, move) = (0, -G_t),
      (wait, wait) = (-F + V_1, -F + V_2).
    * "row" rule: (wait, move) is an equilibrium (sat 2 waiting would pay F - V_2 > G_t) and
      gives sat 1 its largest possible payoff, 0; no other equilibrium does (sat 1 gets 0
      only if sat 2 surely moves). So V = (0, -G_t) at every round: sat 2 moves in round 1.
    * "column" rule: the mirror image, sat 1 moves in round 1, V = (-G_1, 0).
    * "utilitarian": every equilibrium has one move, so the sum is at most -G_t, attained by
      both pure equilibria; the tie goes to sat 1's better one, as under "row".
    """
    n = pc.shape[0]
    theta = np.array([[params.theta(i, t) for i in range(2)] for t in range(1, n + 1)])
    assert params.F > params.G_max
    assert np.all(pc[:, :1] > theta), "waiting must be over both thresholds in every round"
    assert np.all(pc[:, 1:, None] <= theta[:, None, :]), "one manoeuvre must clear the risk"
    g1 = params.G_max / params.kappa ** (n - 1)
    return {"row": ({(None, 1): 1.0}, (0.0, -g1), "Force opponent to maneuver (opponent moves "
                                                  "at step 1)"),
            "column": ({(1, None): 1.0}, (-g1, 0.0), "Move at first instance"),
            "utilitarian": ({(None, 1): 1.0}, (0.0, -g1), None)}


def test_table5_8_strategies_are_the_hand_solved_equilibria(tmp_path, monkeypatch):
    """Our Table 5.8 strategies (n = 2, 3, 4) and the n = 30 game against the game tree solved
    by hand for the Pc tables the experiment computed (the thesis column is not used). The
    n = 30 timing is measured by benchmarks/pc_throughput.py."""
    used = {}
    real = conjunction.pc_table

    def recording(sc, n, dt_s):
        used[n] = real(sc, n, dt_s)
        return used[n]

    monkeypatch.setattr(conjunction, "pc_table", recording)
    text = experiments.table5_8(tmp_path)
    params = GameParams()  # what table5_8 uses, as its title line says
    assert (f"G_max = {params.G_max:g}, kappa = {params.kappa:g}, F = {params.F:g}, theta0 = "
            f"{params.theta0[0]:g}, beta = {params.beta:g})") in text
    assert params.theta0[0] == params.theta0[1]
    with open(tmp_path / "table5_8.csv", newline="") as f:
        rows = {int(r["n"]): r for r in csv.DictReader(f)}
    assert sorted(rows) == [2, 3, 4] and sorted(used) == [2, 3, 4, 30]
    for n, tab in used.items():
        expected = _hand_solved_tree(tab["pc"], params)
        for rule, (outcome, value, wording) in expected.items():
            sol = solve_exact(tab["pc"], params, rule)
            assert sol.outcome.keys() == outcome.keys(), (n, rule)
            for k, p in outcome.items():
                assert sol.outcome[k] == pytest.approx(p, abs=1e-12), (n, rule)
            np.testing.assert_allclose(sol.value, value, atol=1e-12)
            if n <= 4:  # the exponential tree agrees with backward induction
                bf = solve_brute_force(tab["pc"], params, rule)
                np.testing.assert_allclose(bf.value, value, atol=1e-12)
        if n in rows:
            assert rows[n]["ours (row: best for sat 1)"] == expected["row"][2]
            assert rows[n]["ours (column rule)"] == expected["column"][2]
    assert f"n = 30 (12-min rounds): {_hand_solved_tree(used[30]['pc'], params)['row'][2]};" in text


def test_round_times_validation():
    np.testing.assert_allclose(round_times(3, 7200.0, 36000.0), [14400, 21600, 28800])
    with pytest.raises(ValueError, match="n \\(number of rounds\\) must be"):
        round_times(0, 3600.0, 36000.0)
    with pytest.raises(ValueError, match="dt_s"):
        round_times(3, -1.0, 36000.0)
    with pytest.raises(ValueError, match="rounds start before tracking"):
        round_times(20, 3600.0, 36000.0)


def test_cli(tmp_path):
    out = subprocess.run([sys.executable, "-m", "spacemarl.game.experiments", "table5_3",
                          "--out", str(tmp_path)], capture_output=True, text=True, check=True)
    assert "Table 5.3" in out.stdout and (tmp_path / "table5_3.md").exists()


def test_a_game_table_report_has_its_provenance_and_publishes(tmp_path):
    from spacemarl.report.__main__ import main as report_main
    from spacemarl.report.run_report import write

    run = tmp_path / "run"
    text = experiments.table5_3(run)
    md = write(run, "table5_3", 75.0, ["+experiment=table5_3"]).read_text()
    assert md.startswith("# Table 5.3") and text in md
    assert "Sitting: `python -m spacemarl.run +experiment=table5_3`" in md and "commit `" in md and "cores" in md
    assert "Wall time: 1.2 min." in md
    assert (run / "report.csv").read_text() == (run / "table5_3.csv").read_text()
    assert report_main([str(run), "--publish", str(tmp_path / "docs"), "--quiet"]) == 0
    assert (tmp_path / "docs" / "table5_3" / "report.md").read_text() == md
    assert not (tmp_path / "docs" / "table5_3" / "report.png").exists()  # table 5.3 has no figure
    with pytest.raises(ValueError, match="'table5_9' is not a single-run experiment; valid: fig4_2, table5_3"):
        write(run, "table5_9", 1.0)
    assert report_main([str(run), "--table", "table3_3", "--quiet"]) == 2  # a game dir is no sweep
    (run / "run_report.json").rename(run / "game_report.json")  # a run directory of an earlier commit
    assert report_main([str(run), "--quiet"]) == 0
    (run / "game_report.json").rename(run / "run_report.json")
    (run / "run_report.json").write_text("{not json")
    assert report_main([str(run), "--quiet"]) == 2
