"""Chapter-5 experiment functions: outputs written, thesis values printed beside ours."""

import subprocess
import sys

import numpy as np
import pytest

from spacemarl.game import experiments
from spacemarl.game.conjunction import ConjunctionScenario, pc_table, round_times
from spacemarl.game.repeated import solve_exact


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


def test_table5_8_and_n30_solves(tmp_path):
    """n = 30 is solved exactly (its <= 5 s timing is measured by benchmarks/pc_throughput.py)."""
    text = experiments.table5_8(tmp_path)
    assert "Force opponent to maneuver" in text  # the thesis column is printed
    assert (tmp_path / "table5_8.csv").exists()
    sc = ConjunctionScenario()
    sc.initial_states()
    sol = solve_exact(pc_table(sc, 30, 720.0)["pc"])
    assert abs(sum(sol.outcome.values()) - 1) < 1e-9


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
