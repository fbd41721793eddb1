"""Output folders and files are complete or absent: manifests, whole replacement, stale temporaries."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from uasim.errors import InputError
from uasim.fileio import (MANIFEST_NAME, atomic_dir, atomic_path, check_output_dir, read_manifest,
                          remove_stale_temps)


def _write(folder, files):
    with atomic_dir(folder, manifest={"command": "test"}) as tmp:
        for name, text in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_text(text)
    return folder


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_folder_uasim_wrote_is_replaced_whole(tmp_path):
    out = _write(tmp_path / "run", {"a.txt": "1", "frames/000000.ply": "x", "frames/000001.ply": "y"})
    manifest = read_manifest(out)
    assert manifest["written_by"] == "uasim" and manifest["command"] == "test"
    assert [f["path"] for f in manifest["files"]] == ["a.txt", "frames/000000.ply", "frames/000001.ply"]
    # A second run with fewer frames leaves none of the first run's files behind.
    _write(out, {"frames/000000.ply": "z"})
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        "frames/000000.ply", MANIFEST_NAME]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporaries, no parked old folder


def test_manifest_has_no_dates_so_bytes_repeat(tmp_path):
    a = _write(tmp_path / "a", {"x.txt": "same"})
    b = _write(tmp_path / "b", {"x.txt": "same"})
    assert (a / MANIFEST_NAME).read_bytes() == (b / MANIFEST_NAME).read_bytes()


def test_a_foreign_folder_is_refused_unless_overwrite(tmp_path):
    mine = tmp_path / "photos"
    mine.mkdir()
    (mine / "holiday.jpg").write_text("precious")
    with pytest.raises(InputError, match=r"'.*photos' exists and was not written by uasim .* --overwrite"):
        check_output_dir(mine)
    with pytest.raises(InputError, match="was not written by uasim"):
        _write(mine, {"a.txt": "1"})
    assert (mine / "holiday.jpg").read_text() == "precious"
    _write_over = atomic_dir(mine, overwrite=True)
    with _write_over as tmp:
        (tmp / "a.txt").write_text("1")
    assert sorted(p.name for p in mine.iterdir()) == ["a.txt", MANIFEST_NAME]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert check_output_dir(empty) == empty  # an empty folder is fine


def test_a_failed_run_leaves_the_previous_output_as_it_was(tmp_path):
    out = _write(tmp_path / "run", {"a.txt": "old"})
    before = (out / MANIFEST_NAME).read_bytes()
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out) as tmp:
            (tmp / "a.txt").write_text("new")
            raise KeyboardInterrupt
    assert (out / "a.txt").read_text() == "old" and (out / MANIFEST_NAME).read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


@pytest.mark.parametrize("where, pattern", [
    ("file", "exists and is not a folder"),
    ("missing/run", "output folder '.*missing' does not exist"),
    (".", "is the current folder or above it"),
])
def test_bad_output_folders(tmp_path, monkeypatch, where, pattern):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match=pattern):
        check_output_dir(where)


def test_stale_temporaries_of_dead_runs_are_removed_and_nothing_else(tmp_path):
    dead, alive = _dead_pid(), os.getpid()
    stale_dir = tmp_path / f".run.uasim-tmp.{dead}.0123abcd"
    stale_old = tmp_path / f".run.uasim-old.{dead}.0123abcd"
    stale_file = tmp_path / f".forest.usdc.uasim-tmp.{dead}.89abcdef.usdc"
    live_dir = tmp_path / f".run.uasim-tmp.{alive}.fedcba98"
    for d in (stale_dir, stale_old, live_dir):
        d.mkdir()
        (d / "part.ply").write_text("half")
    stale_file.write_text("half")
    users = [tmp_path / ".run.backup", tmp_path / f".run.uasim-tmp.{dead}", tmp_path / "run.uasim-tmp.1.0123abcd"]
    for u in users:
        u.write_text("mine")
    _write(tmp_path / "run", {"a.txt": "1"})
    assert not stale_dir.exists() and not stale_old.exists()
    assert stale_file.exists()  # another output name: removed by the next write of forest.usdc
    with atomic_path(tmp_path / "forest.usdc") as tmp:
        tmp.write_text("whole")
    assert not stale_file.exists()
    assert live_dir.exists() and all(u.read_text() == "mine" for u in users)
    assert remove_stale_temps(tmp_path / "run") == []


def test_atomic_path_temporaries_keep_the_suffix_and_are_tagged(tmp_path):
    with atomic_path(tmp_path / "scan.las") as tmp:
        assert tmp.suffix == ".las" and ".uasim-tmp." in tmp.name and tmp.name.startswith(".scan.las.")
        tmp.write_text("x")


def test_output_folder_manifest_from_render(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    from uasim.frames import world_from_body
    from uasim.scenes.render import render

    path = tmp_path / "box.obj"
    trimesh.creation.box(extents=(10, 10, 4)).export(path)
    render(path, poses=world_from_body(0.0, 0.0, 0.0, 0.0), times_s=[0.0], sensors=["generic-2d"],
           out_dir=tmp_path / "out")
    manifest = json.loads((tmp_path / "out" / MANIFEST_NAME).read_text())
    assert manifest["command"] == "render" and manifest["sensors"] == ["generic-2d"]
    assert [f["path"] for f in manifest["files"]] == ["generic-2d.ply"]
