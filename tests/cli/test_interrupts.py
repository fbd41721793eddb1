"""Killed and interrupted runs: no partial output, no temporaries after a catchable signal, a clean re-run
after SIGKILL, and outputs refused before any work."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from uasim.fileio import MANIFEST_NAME

pytest.importorskip("uasim.flightsim.trajectory")


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A closed 20 m x 12 m x 5 m box and a 20 s straight trajectory through it."""
    import trimesh

    folder = tmp_path_factory.mktemp("room")
    box = trimesh.creation.box(extents=(20.0, 12.0, 5.0))
    box.apply_translation((0.0, 0.0, 2.0))
    box.export(folder / "room.obj")
    t = np.linspace(0.0, 20.0, 41)
    rows = np.stack([t, -8.0 + 0.8 * t, 0 * t, 1.5 + 0 * t, 0 * t, 0 * t, 0 * t], axis=1)
    np.savetxt(folder / "trajectory.csv", rows, delimiter=",", header="t_s,x_m,y_m,z_m,psi_rad,phi_rad,gamma_rad",
               comments="")
    return folder


def _render_cmd(room, out, rate_hz):
    return [sys.executable, "-m", "uasim.cli.main", "render", str(room / "room.obj"), "--trajectory",
            str(room / "trajectory.csv"), "--rate", str(rate_hz), "--sensor", "velodyne-vlp16", "-o", str(out)]


def _temporaries(folder, name="out"):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f".{name}.uasim-"))


def _start_and_wait_for_frames(cmd, folder, timeout_s=120.0, ignore=()):
    """Start ``cmd`` (with the signals ``ignore`` ignored, the others at their defaults, whatever this
    process inherited); return it once its temporary output folder holds at least two frames."""
    def signals():
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN if sig in ignore else signal.SIG_DFL)

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=signals)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for name in _temporaries(folder):
            if len(list((folder / name).rglob("*.ply"))) >= 2:
                return proc
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be interrupted: {proc.stderr.read()}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail("no frames appeared")


def _files(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def _consistent(out):
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    listed = sorted(f["path"] for f in manifest["files"])
    assert sorted(set(_files(out)) - {MANIFEST_NAME}) == listed
    return manifest


def test_sigterm_removes_the_temporary_folder_and_says_so(room, tmp_path):
    proc = _start_and_wait_for_frames(_render_cmd(room, tmp_path / "out", 20), tmp_path)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert err.strip().splitlines()[-1] == "uasim: terminated by SIGTERM" and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_an_ignored_sighup_stays_ignored(room, tmp_path):
    """Under nohup (SIGHUP ignored) a hang-up does not stop the run."""
    proc = _start_and_wait_for_frames(_render_cmd(room, tmp_path / "out", 2), tmp_path, ignore=(signal.SIGHUP,))
    proc.send_signal(signal.SIGHUP)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert _consistent(tmp_path / "out")["frames"] == 41 and _temporaries(tmp_path) == []


def test_sigkill_then_rerun_leaves_one_complete_output(room, tmp_path):
    out = tmp_path / "out"
    proc = _start_and_wait_for_frames(_render_cmd(room, out, 20), tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not out.exists() and len(_temporaries(tmp_path)) == 1  # killed: the output is absent, not partial

    done = subprocess.run(_render_cmd(room, out, 0.5), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert _temporaries(tmp_path) == []  # the dead run's folder was removed
    assert _consistent(out)["frames"] == 11
    first = _files(out)

    # Killed while replacing it, the earlier output stays whole; the next run replaces it, with no old frame left.
    proc = _start_and_wait_for_frames(_render_cmd(room, out, 20), tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert _files(out) == first and _consistent(out)["frames"] == 11
    done = subprocess.run(_render_cmd(room, out, 0.25), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert _consistent(out)["frames"] == 6 and len(list((out / "velodyne-vlp16").iterdir())) == 6
    assert _temporaries(tmp_path) == []


def test_fly_refuses_a_bad_output_folder_before_flying(run_cli, tmp_path, monkeypatch):
    import uasim.pipeline

    def never(*args, **kwargs):
        raise AssertionError("the flight ran before the output folder was checked")

    monkeypatch.setattr(uasim.pipeline, "run_flight", never)
    res = run_cli("fly", "-o", tmp_path / "nodir" / "out")
    assert res.code == 2 and res.err.strip() == f"uasim: error: output folder '{tmp_path / 'nodir'}' does not exist"
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    res = run_cli("fly", "-o", tmp_path / "mine")
    assert res.code == 2 and "was not written by uasim" in res.err and len(res.err.strip().splitlines()) == 1
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_render_refuses_a_foreign_folder_before_loading(run_cli, room, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    res = run_cli("render", tmp_path / "missing.usda", "--pose", "0,0,1,0", "--sensor", "generic-2d",
                  "-o", tmp_path / "mine")
    assert res.code == 2 and "was not written by uasim" in res.err  # not "scene does not exist": checked first
    res = run_cli("render", room / "room.obj", "--pose", "0,0,1,0", "--sensor", "generic-2d", "-o",
                  tmp_path / "mine", "--overwrite")
    assert res.code == 0, res.err
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["generic-2d.ply", MANIFEST_NAME]


def test_las_bytes_do_not_depend_on_the_day(room, tmp_path):
    laspy = pytest.importorskip("laspy")
    from uasim.scenes.pointcloud_io import LAS_CREATION_DATE

    cmd = [sys.executable, "-m", "uasim.cli.main", "render", str(room / "room.obj"), "--pose", "0,0,1,0",
           "--sensor", "generic-2d", "--format", "las", "-o"]
    env = {**os.environ, "TZ": "UTC"}
    subprocess.run(cmd + [str(tmp_path / "a")], check=True, capture_output=True, env=env)
    # Another day in the process's clock (a time zone 14 h ahead is the next calendar day for most of the day).
    subprocess.run(cmd + [str(tmp_path / "b")], check=True, capture_output=True, env={**env, "TZ": "Etc/GMT-14"})
    a, b = (tmp_path / "a" / "generic-2d.las").read_bytes(), (tmp_path / "b" / "generic-2d.las").read_bytes()
    assert a == b
    assert laspy.read(tmp_path / "a" / "generic-2d.las").header.creation_date == LAS_CREATION_DATE


@pytest.mark.parametrize("wrapped", [False, True])
def test_an_interruption_wrapped_by_compiled_code_ends_as_the_interruption(run_cli, monkeypatch, wrapped):
    """A signal handler's exception raised inside a numba kernel's dispatch comes out as a SystemError
    whose cause is the interruption; it must end the run as the bare interruption does."""
    from uasim.cli import _sensors, main

    def interrupted(*args, **kwargs):
        if not wrapped:
            raise main.Terminated(signal.SIGTERM)
        try:
            raise main.Terminated(signal.SIGTERM)
        except main.Terminated as exc:
            raise SystemError("CPUDispatcher(<function _returns_kernel>) returned a result with an exception set") \
                from exc

    monkeypatch.setattr(_sensors.sensors, "callback", interrupted)
    res = run_cli("sensors", "list")
    assert res.code == 128 + signal.SIGTERM
    assert res.err.strip() == "uasim: terminated by SIGTERM"


def test_an_unrelated_system_error_still_shows_its_traceback(run_cli, monkeypatch):
    from uasim.cli import _sensors

    def broken(*args, **kwargs):
        raise SystemError("a bug")

    monkeypatch.setattr(_sensors.sensors, "callback", broken)
    with pytest.raises(SystemError, match="a bug"):
        run_cli("sensors", "list")


def test_a_command_that_reports_an_interruption_and_exits_is_not_reported_again(run_cli, monkeypatch):
    """sys.exit inside an except block carries the interruption as its context: it must stay the exit."""
    import click

    from uasim.cli import _sensors

    def handled(*args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            click.echo("uasim: interrupted; saved", err=True)
            sys.exit(130)

    monkeypatch.setattr(_sensors.sensors, "callback", handled)
    res = run_cli("sensors", "list")
    assert res.code == 130 and res.err.strip().splitlines() == ["uasim: interrupted; saved"]
