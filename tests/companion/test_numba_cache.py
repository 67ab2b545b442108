"""numba's kernel cache is found from a read-only install too (protocol/numba_cache.py).

A process whose package folder and home are both unwritable is made for real: a copy of
`companion` (or of `sitl_sim`, whose ground traffic has compiled kernels too) whose
``__pycache__`` entries are plain files (so no folder can be made
there, even by root) and a HOME that is a file. Without the fallback, numba refuses to
define a cached kernel ("no locator available"); with it, the kernels cache in a
private folder of the temporary directory, and a second process loads them from there.
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from protocol import numba_cache
from protocol.numba_cache import choose_cache_dir
from tests.processes import ROOT

# Per package with kernels: a call that compiles one, then where its cache went.
_PROBES = {
    "companion": ("import companion.tracking.kalman as k, numpy as np; "
                  "x = np.zeros(6); P = np.eye(6); k.predict(x, P, np.eye(6), np.eye(6)); "
                  "print(k._predict._cache._cache_path)"),
    "sitl_sim": ("import sitl_sim.ground.drive as d; d.warm_up(); "
                 "print(d.drive._cache._cache_path)"),
}


def _read_only_copy(tmp_path: Path, package: str = "companion") -> Path:
    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT / package, pkg / package,
                    ignore=shutil.ignore_patterns("__pycache__"))
    for folder in [pkg / package, *[p for p in (pkg / package).rglob("*") if p.is_dir()]]:
        (folder / "__pycache__").write_text("not a folder\n")
    return pkg


def _run(pkg: Path, tmp_path: Path, package: str = "companion", **env
         ) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items()
            if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "PYTHONPATH")}
    return subprocess.run([sys.executable, "-c", _PROBES[package]], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300,
                          env={**base, "PYTHONPATH": str(pkg), **env})


@pytest.mark.parametrize("package", list(_PROBES))
def test_a_read_only_install_caches_in_a_private_temp_folder(tmp_path, package):
    pkg = _read_only_copy(tmp_path, package)
    home = tmp_path / "home-is-a-file"
    home.write_text("")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    first = _run(pkg, tmp_path, package, HOME=str(home), TMPDIR=str(tmp))
    assert first.returncode == 0, first.stderr
    cache = Path(first.stdout.strip())
    private = tmp / f"relay-uav-numba-{os.getuid()}"
    assert cache.is_relative_to(private)
    assert stat.S_IMODE(private.stat().st_mode) == 0o700
    assert any(cache.glob("*.nbi")) and any(cache.glob("*.nbc"))  # compiled and saved
    again = _run(pkg, tmp_path, package, HOME=str(home), TMPDIR=str(tmp),
                 NUMBA_DEBUG_CACHE="1")
    assert again.returncode == 0, again.stderr
    assert "data loaded" in again.stdout and "data saved" not in again.stdout


def test_numba_cache_dir_set_by_the_user_wins(tmp_path):
    pkg = _read_only_copy(tmp_path)
    home = tmp_path / "home-is-a-file"
    home.write_text("")
    mine = tmp_path / "mine"
    res = _run(pkg, tmp_path, HOME=str(home), TMPDIR=str(tmp_path), NUMBA_CACHE_DIR=str(mine))
    assert res.returncode == 0, res.stderr
    assert Path(res.stdout.strip()).is_relative_to(mine)
    assert not (tmp_path / f"relay-uav-numba-{os.getuid()}").exists()


def test_numba_keeps_its_own_choice_where_it_has_one(tmp_path):
    calls = []

    def probe(folder):
        calls.append(folder)
        return folder.name == "__pycache__"

    assert choose_cache_dir(tmp_path, user_dir=tmp_path / "u", probe=probe) is None
    assert calls == [tmp_path / "__pycache__"]  # beside the source: numba's first choice
    assert choose_cache_dir(tmp_path, user_dir=tmp_path / "u",
                            probe=lambda f: f.name == "u") is None
    got = choose_cache_dir(tmp_path, user_dir=tmp_path / "u", probe=lambda f: False,
                           temp_dir=lambda: tmp_path / "private")
    assert got == tmp_path / "private"


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX ownership")
def test_a_temp_folder_others_may_write_is_not_used(tmp_path, monkeypatch):
    monkeypatch.setattr(numba_cache.tempfile, "tempdir", str(tmp_path))
    shared = tmp_path / f"relay-uav-numba-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)
    assert numba_cache._private_temp_dir() is None
    fresh = choose_cache_dir(tmp_path, user_dir=tmp_path / "u", probe=lambda f: False)
    assert fresh is not None and fresh != shared and fresh.is_relative_to(tmp_path)
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o700  # tempfile.mkdtemp's
