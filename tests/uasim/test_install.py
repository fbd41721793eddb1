"""A normal (non-editable) install: one top-level package, and it runs read-only with an unwritable home.

The package is installed with ``pip install --target`` from a copy of the sources, then used by a
process that can write neither the install nor its home: as the unprivileged ``nobody`` user when
the tests run as root (root writes through permission bits), else after ``chmod -R a-w``. Its only
writable places are its working folder and a fresh temporary folder, where the numba kernel cache
must then go (see ``uasim/_numba.py``).
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.readonly import read_only_runner

REPO = Path(__file__).resolve().parents[2]
SOURCES = ("pyproject.toml", "README.md", "uasim", "forestgen", "flightsim", "scenes", "cli")


def _copy_sources(dest: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in SOURCES:
        src = REPO / name
        (shutil.copytree(src, dest / name, ignore=ignore) if src.is_dir() else shutil.copy2(src, dest / name))


@pytest.fixture(scope="module")
def installed():
    """(install folder, scratch root) with uasim installed, not editable, under ``install/``."""
    pytest.importorskip("setuptools", minversion="77")
    scratch = Path(tempfile.mkdtemp(prefix="uasim-install-test-"))
    scratch.chmod(0o755)
    try:
        src, target = scratch / "src", scratch / "install"
        src.mkdir()
        _copy_sources(src)
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                        "--no-compile", "--target", str(target), str(src)], check=True, capture_output=True)
        yield target, scratch
    finally:
        for path in [scratch, *scratch.rglob("*")]:  # give write back so the folder can be removed
            if not path.is_symlink() and path.exists():
                path.chmod(path.stat().st_mode | stat.S_IWUSR)
        shutil.rmtree(scratch, ignore_errors=True)


def test_one_top_level_package(installed):
    target, _ = installed
    top = sorted(p.name for p in target.iterdir() if p.name != "bin")
    assert [t for t in top if not t.endswith(".dist-info")] == ["uasim"]
    for sub in ("forestgen", "flightsim", "scenes", "cli"):
        assert (target / "uasim" / sub / "__init__.py").is_file()
    assert (target / "uasim" / "flightsim" / "data" / "aircraft" / "default.toml").is_file()
    assert (target / "uasim" / "scenes" / "data" / "sensors" / "velodyne-vlp16.toml").is_file()


def test_read_only_install_with_unwritable_home_flies_and_renders(installed):
    target, scratch = installed
    work, tmp, home = scratch / "work", scratch / "tmp", target / "home"  # the home lies in the read-only tree
    for folder in (work, tmp, home):
        folder.mkdir()
    prefix, how = read_only_runner(target)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_", "PYTHON"))}
    env.update(HOME=str(home), TMPDIR=str(tmp), PYTHONPATH=str(target), PYTHONDONTWRITEBYTECODE="1",
               UASIM_TEST_RO=str(target))

    def run(*args):
        return subprocess.run([*prefix, sys.executable, *map(str, args)], cwd=work, env=env, capture_output=True,
                              text=True, timeout=600)

    probe = run("-c", "import os, uasim.scenes, uasim.flightsim; print(uasim.scenes.__file__); "
                      "print(uasim.flightsim.__file__); print(os.access(os.environ['HOME'], os.W_OK))")
    assert probe.returncode == 0, probe.stderr
    lines = probe.stdout.split()
    assert all(line.startswith(str(target)) for line in lines[:2])  # the install, not the editable checkout
    assert lines[2] == "False", f"the home is writable ({how})"

    r = run("-m", "uasim.cli.main", "forest", "generate", "-o", "forest.usdc", "--size", "300", "300",
            "--clearing-radius", "25")
    assert r.returncode == 0, r.stderr
    r = run("-m", "uasim.cli.main", "fly", "--scene", "forest.usdc", "--quiet", "-o", "report")
    assert r.returncode == 0, r.stderr
    assert "cannot cache" not in r.stderr and (work / "report" / "summary.json").is_file()
    r = run("-m", "uasim.cli.main", "render", "forest.usdc", "--pose", "0,0,10,0", "--sensor", "velodyne-vlp16",
            "--sensor", "realsense-d435", "-o", "frames")
    assert r.returncode == 0, r.stderr
    assert list(tmp.glob("uasim-numba-*/**/*.nbi")), "the kernels were not cached in the temporary folder"
