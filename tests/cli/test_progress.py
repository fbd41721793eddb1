"""The phase reporter on stderr (``uasim.cli._progress``) and the phases ``fly``, ``forest generate`` and
``render`` report through it."""

from __future__ import annotations

import io
import re
import time
import warnings

import numpy as np
import pytest

from uasim.cli._progress import COMPILING, PhaseReporter


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _phases(err: str) -> list[str]:
    """The phase names of the finished lines ``uasim: <phase>: <seconds> s`` in ``err``."""
    return re.findall(r"^uasim: (.+): \d+\.\d s$", err, flags=re.M)


def test_one_line_per_finished_phase_off_a_terminal():
    out = io.StringIO()
    with PhaseReporter(out) as phase:
        phase("first")
        step = phase("second", 4)
        for k in range(1, 5):
            step(k)
        phase("second", 1.0)(0.5)  # the phase under way goes on: still one line
        phase("third")
    assert all(re.fullmatch(r"uasim: \w+: \d+\.\d s", line) for line in out.getvalue().splitlines())
    assert _phases(out.getvalue()) == ["first", "second", "third"]
    assert "\r" not in out.getvalue() and "[" not in out.getvalue()


def test_a_failed_phase_prints_nothing_and_quiet_prints_nothing():
    out = io.StringIO()
    with pytest.raises(ValueError), PhaseReporter(out) as phase:
        phase("reading")
        phase("checking")
        raise ValueError("bad input")
    assert _phases(out.getvalue()) == ["reading"]
    out = io.StringIO()
    with PhaseReporter(out, enabled=False) as phase:
        phase("anything", 3)(2)
    assert out.getvalue() == ""


def test_a_terminal_gets_an_animated_bar_then_the_finished_line():
    out = _Terminal()
    with PhaseReporter(out, interval_s=0.01) as phase:
        step = phase("rendering cam", 8)
        step(4)
        time.sleep(0.1)
        phase("writing")
        time.sleep(0.05)
    text = out.getvalue()
    assert re.search(r"\r[|/\\-] rendering cam \[#{12}-{12}\]  50% 4/8", text)
    assert re.search(r"\r[|/\\-] writing  \d+\.\d s", text)
    assert _phases(text.replace("\r\033[K", "\n")) == ["rendering cam", "writing"]
    out = _Terminal()
    with pytest.raises(KeyboardInterrupt), PhaseReporter(out, interval_s=0.01) as phase:
        phase("flying", 1.0)(0.3)
        time.sleep(0.05)
        raise KeyboardInterrupt
    assert out.getvalue().endswith("\r\033[K") and "uasim: flying" not in out.getvalue()


def test_numba_compiles_are_reported_as_their_own_phase():
    from uasim._numba import numba

    @numba.njit(cache=False)
    def fresh(x):  # never compiled before: numba compiles it at the first call
        return x * 2.0 + 1.0

    out = _Terminal()
    with PhaseReporter(out, interval_s=0.005) as phase:
        phase("flying", 1.0)
        assert fresh(np.float64(1.0)) == 3.0
        phase("writing outputs")
        assert fresh(np.float64(2.0)) == 5.0  # compiled: no second compile line
    text = out.getvalue().replace("\r\033[K", "\n")
    assert _phases(text) == [COMPILING, "flying", "writing outputs"]


def test_fly_reports_every_phase_on_stderr_in_order(run_cli, tmp_path):
    mission = tmp_path / "short.toml"
    mission.write_text("waypoints = [[0, 0, 10], [40, 0, 10]]\nreturn_to_origin = false\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # no deprecated click stream call
        r = run_cli("fly", "--mission", mission, "-o", tmp_path / "out")
    assert r.code == 0, r.err
    phases = [p for p in _phases(r.err) if p != COMPILING]  # the compile line appears on a cold cache only
    assert phases == ["checking the inputs", "generating the forest", "preparing the geometry", "flying",
                      "summarising the flight", "writing outputs"]
    assert len(r.err.splitlines()) == len(_phases(r.err))
    r = run_cli("fly", "--mission", mission, "--quiet", "-o", tmp_path / "quiet")
    assert r.code == 0 and r.err == ""


def test_forest_generate_reports_placing_meshes_and_writing(run_cli, tmp_path):
    r = run_cli("forest", "generate", "-o", tmp_path / "f.usdc", "--size", "100", "80", "--density", "0.01")
    assert r.code == 0, r.err
    assert _phases(r.err) == ["placing trees", "sizing trees, shaping the terrain", "building meshes",
                              "writing f.usdc", "reading the scene summary back"]
    r = run_cli("forest", "generate", "-o", tmp_path / "g.usdc", "--size", "100", "80", "--quiet")
    assert r.code == 0 and r.err == ""


def test_render_reports_loading_and_each_sensor(run_cli, tmp_path):
    import trimesh

    scene = tmp_path / "box.obj"
    trimesh.creation.box(extents=(20.0, 20.0, 8.0)).export(scene)
    csv = tmp_path / "trajectory.csv"
    csv.write_text("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,0,0\n1,1,0,0,0\n")
    r = run_cli("render", scene, "--trajectory", csv, "--rate", "2", "--sensor", "generic-2d-5deg",
                "--sensor", "generic-2d", "-o", tmp_path / "out")
    assert r.code == 0, r.err
    assert [p for p in _phases(r.err) if p != COMPILING] == [
        "loading the scene", "rendering generic-2d-5deg", "rendering generic-2d"]
