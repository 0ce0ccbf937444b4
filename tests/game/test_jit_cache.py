"""numba kernels on an install where numba can write no cache: they compile per process.

The read-only install is a copy of the package in which every cache location numba tries is
blocked: a regular file named ``__pycache__`` in each package folder (the in-tree cache),
NUMBA_CACHE_DIR and HOME/XDG_CACHE_HOME below a regular file (the user caches), and, where
the tests do not run as root, no write permission either. A fresh interpreter imports the
copy, checks that numba itself finds no cache locator there, and evaluates the kernels.
"""

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
from numba.core import caching

import spacemarl

PACKAGE = Path(spacemarl.__file__).parent

SCRIPT = r"""
import json, sys
import numpy as np
from numba.core import caching
import spacemarl
from spacemarl.game import gravity, pc

out = {"package": spacemarl.__file__}
kernels = {"pc._pc_plane": pc._pc_plane, "pc._pc_states_batch": pc._pc_states_batch,
           "pc._pc_encounter_batch": pc._pc_encounter_batch,
           "gravity._harmonics": gravity._harmonics}
out["locator_errors"] = {}
for name, k in kernels.items():
    try:
        caching.FunctionCache(k.py_func)
        out["locator_errors"][name] = None
    except RuntimeError as e:
        out["locator_errors"][name] = str(e)
out["caches"] = {name: type(k._cache).__name__ for name, k in kernels.items()}
cases = [c for c in json.loads(open(sys.argv[1]).read()) if c["expected_pc"] is not None]
args = [np.array([np.asarray(c[k], float)[:3, :3] if k[0] == "C" else c[k] for c in cases])
        for k in ("r1", "v1", "C1", "r2", "v2", "C2", "HBR")]
out["pc"] = pc.pc_foster(*args).tolist()
out["expected"] = [c["expected_pc"] for c in cases]
out["pc_hbr_0_inf"] = pc.pc_foster_encounter([1.0, 0.0], np.eye(2), np.array([0.0, np.inf])).tolist()
C, S = gravity.load_egm96(2, 0)
r = np.array([[7000.0, 100.0, 2000.0], [-3000.0, 5000.0, -4000.0]])
out["harmonics"] = gravity.accel_harmonics(r, C, S).tolist()
out["j2"] = gravity.accel_j2(r, j2=gravity.j2_from_egm96(), mu=gravity.EGM96_GM,
                             re=gravity.EGM96_RADIUS).tolist()
if "--envs" in sys.argv:
    from spacemarl.envs import cpu_kernels
    out["env_kernel_cache"] = type(cpu_kernels.observe_serial._cache).__name__
print(json.dumps(out))
"""


def _read_only_copy(tmp_path: Path) -> tuple[Path, dict]:
    site = tmp_path / "site"
    shutil.copytree(PACKAGE, site / "spacemarl",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", "*.pyc"))
    for d in [site / "spacemarl", *(p for p in (site / "spacemarl").rglob("*") if p.is_dir())]:
        (d / "__pycache__").write_text("blocks the in-tree cache\n")
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    if os.geteuid() != 0:  # root writes through permissions; the blockers above still hold
        for p in [site, *site.rglob("*")]:
            p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1", PYTHONNOUSERSITE="1",
               NUMBA_CACHE_DIR=str(blocker / "numba"), HOME=str(blocker / "home"),
               XDG_CACHE_HOME=str(blocker / "cache"))
    return site, env


def _run(tmp_path: Path, *extra: str) -> dict:
    site, env = _read_only_copy(tmp_path)
    cases = site / "spacemarl" / "data" / "pc_alfano2009.json"
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(cases), *extra], env=env,
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert Path(out["package"]).is_relative_to(site)  # the copy, not the working tree
    return out


def test_game_kernels_compile_and_are_right_without_a_writable_cache(tmp_path):
    out = _run(tmp_path)
    # numba itself finds no cache location for these kernels ...
    for name, err in out["locator_errors"].items():
        assert err is not None and "no locator available" in err, name
    # ... so they run uncached, and still give the right numbers
    assert set(out["caches"].values()) == {"NullCache"}
    np.testing.assert_allclose(out["pc"], out["expected"], rtol=1e-9)
    assert out["pc_hbr_0_inf"] == [0.0, 1.0]
    np.testing.assert_allclose(out["harmonics"], out["j2"], rtol=1e-13)


@pytest.mark.slow
def test_env_kernels_import_without_a_writable_cache(tmp_path):
    out = _run(tmp_path, "--envs")
    assert out["env_kernel_cache"] == "NullCache"


def test_njit_cached_caches_where_it_can_and_falls_back_where_it_cannot(monkeypatch):
    from spacemarl.utils.jit import njit_cached

    def f(x):
        return 2.0 * x

    try:
        caching.FunctionCache(f)
        writable = True
    except RuntimeError:
        writable = False
    cached = njit_cached()(f)
    assert (type(cached._cache).__name__ != "NullCache") == writable
    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])  # numba finds no location
    with pytest.raises(RuntimeError, match="no locator available"):
        numba.njit(cache=True)(f)
    uncached = njit_cached(fastmath=False)(f)
    assert type(uncached._cache).__name__ == "NullCache"
    assert uncached(1.5) == 3.0


def test_njit_cached_keeps_other_errors_and_owns_the_cache_option(monkeypatch):
    from spacemarl.utils.jit import njit_cached

    def boom(self, *a, **k):
        raise RuntimeError("some other numba failure")

    monkeypatch.setattr(caching.CacheImpl, "__init__", boom)
    with pytest.raises(RuntimeError, match="some other numba failure"):
        njit_cached()(lambda x: x)
    with pytest.raises(ValueError, match="njit_cached sets cache itself.*cache=False"):
        njit_cached(cache=False)
