"""Packaging: the SPDX licence string, one version source and the console script, and the built wheel and sdist
installed into a fresh venv and run from outside the source tree."""
import pathlib
import pytest

tomllib = pytest.importorskip("tomllib")

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_license_is_an_spdx_string_and_the_file_exists():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["license"] == "MIT"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")


def test_version_has_one_source():
    import spacemarl
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in meta["project"] and "version" in meta["project"]["dynamic"]
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "spacemarl.__version__"}
    assert meta["project"]["scripts"]["spacemarl"] == "spacemarl.__main__:main"
    from spacemarl.__main__ import main
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["--version"]) == 0
    assert buf.getvalue().strip() == f"spacemarl {spacemarl.__version__}"


def _run(cmd, cwd, env=None, timeout=600):
    import subprocess
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


@pytest.mark.slow
def test_wheel_and_sdist_install_and_run_outside_the_source_tree(tmp_path):
    """`python -m build` (sdist, then the wheel from it) and the wheel in a fresh venv, not editable.

    The venv borrows the dependencies already installed in this interpreter's site-packages (a .pth
    line: no downloads) but not the editable install of spacemarl (its finder is not run from there);
    everything runs from a directory outside the source tree.
    """
    import os
    import shutil
    import sys
    import sysconfig
    pytest.importorskip("build")
    import spacemarl
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "*.egg-info", "__pycache__", "outputs",
                                                             "multirun", "wandb", ".pytest_cache", "build", "dist"))
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", dist, src], cwd=src)
    version = spacemarl.__version__
    wheel, sdist = dist / f"spacemarl-{version}-py3-none-any.whl", dist / f"spacemarl-{version}.tar.gz"
    assert wheel.exists() and sdist.exists(), sorted(p.name for p in dist.iterdir())
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", venv], cwd=tmp_path)
    py = venv / "bin" / "python"
    site = _run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp_path).stdout.strip()
    (pathlib.Path(site) / "_spacemarl_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([py, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", "--ignore-installed", wheel], cwd=tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(WANDB_MODE="offline", MPLBACKEND="Agg", PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    where = _run([py, "-c", "import spacemarl, spacemarl.run, hydra_plugins.spacemarl_launchers as l; "
                  "print(spacemarl.__file__); print(l.__file__); print(spacemarl.run.CONF_DIR)"], cwd=work, env=env)
    for line in where.stdout.split():
        assert line.startswith(site) and not line.startswith(str(ROOT)), where.stdout
    assert _run([venv / "bin" / "spacemarl", "--version"], cwd=work, env=env).stdout.strip() == f"spacemarl {version}"
    # Hydra finds the launchers in the installed namespace package by itself
    plugins = _run([py, "-m", "spacemarl.run", "--info", "plugins"], cwd=work, env=env).stdout
    assert "SubmititSlurmLauncher" in plugins and "RayLauncher" in plugins
    run = _run([py, "-m", "spacemarl.run", "budget=smoke", "logger.progress_bar=false"], cwd=work, env=env)
    summaries = list((work / "outputs").glob("default/*/summary.json"))
    assert len(summaries) == 1, run.stdout[-2000:]
    cdm = pathlib.Path(site) / "spacemarl" / "data" / "cdm" / "AlfanoTestCase01.cdm"
    pc = _run([py, "-m", "spacemarl.game.pc", cdm], cwd=work, env=env).stdout
    assert "AlfanoTestCase01.cdm" in pc and "Pc (Foster 2D) : 1.4674" in pc, pc  # Alfano case 1: 0.146749
