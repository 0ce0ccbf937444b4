"""Packaging metadata: the SPDX licence string (no setuptools deprecation on install)."""
import pathlib
import pytest

tomllib = pytest.importorskip("tomllib")

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_license_is_an_spdx_string_and_the_file_exists():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["license"] == "MIT"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
