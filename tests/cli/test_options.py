"""Option names shared by the commands (``-o/--output``, ``--out`` kept on ``render``) and the preset
names ``--help`` lists."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).parents[2]


@pytest.fixture(scope="module")
def box_obj(tmp_path_factory):
    import trimesh

    path = tmp_path_factory.mktemp("scene") / "box.obj"
    trimesh.creation.box(extents=(20.0, 20.0, 8.0)).export(path)
    return path


@pytest.mark.parametrize("command", [["fly"], ["render"], ["forest", "generate"], ["sweep", "run"],
                                     ["sweep", "replay"]])
def test_every_output_option_is_dash_o_output(run_cli, command):
    r = run_cli(*command, "--help")
    assert r.code == 0, r.err
    assert "-o, --output" in r.out and "--out " not in r.out


@pytest.mark.parametrize("flag", ["-o", "--output", "--out"])
def test_render_takes_the_output_folder_by_every_name(run_cli, box_obj, tmp_path, flag):
    out = tmp_path / "out"
    r = run_cli("render", box_obj, "--pose", "0,0,0,0", "--sensor", "generic-2d-5deg", flag, out)
    assert r.code == 0, r.err
    assert (out / "generic-2d-5deg.ply").is_file()


def test_render_output_missing_or_given_twice_is_one_line(run_cli, box_obj, tmp_path):
    r = run_cli("render", box_obj, "--pose", "0,0,0,0", "--sensor", "generic-2d")
    assert r.code == 2 and r.err.strip().splitlines() == [
        "uasim: error: Missing option '-o' / '--output'. (see 'uasim --help')"]
    r = run_cli("render", box_obj, "--pose", "0,0,0,0", "--sensor", "generic-2d", "-o", tmp_path / "a",
                "--out", tmp_path / "b")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "--out is its old name" in r.err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def _shipped(folder: str) -> list[str]:
    return sorted(p.stem for p in (REPO / folder).glob("*.toml"))


def test_fly_help_lists_the_shipped_missions_aircraft_and_sensors(run_cli):
    r = run_cli("fly", "--help")
    assert r.code == 0, r.err
    presets = r.out.split("Shipped presets:")[1]
    rows = {}
    for line in presets.strip().splitlines():  # "--option  names" rows, continued on indented lines
        if line.strip().startswith("--"):
            key, _, rest = line.strip().partition(" ")
            rows[key] = rest
        else:
            rows[key] += " " + line
    names = {k: sorted(n.strip() for n in v.split(",")) for k, v in rows.items()}
    assert names["--mission"] == _shipped("flightsim/data/missions")
    assert names["--aircraft"] == _shipped("flightsim/data/aircraft")
    assert names["--sensor"] == sorted(_shipped("scenes/data/sensors") + _shipped("flightsim/data/sensors"))
    r = run_cli("render", "--help")
    assert "velodyne-vlp16" in r.out.split("Shipped presets:")[1] and "mems-imu" not in r.out


def test_fly_help_loads_neither_open3d_nor_usd():
    code = ("import sys\nfrom uasim.cli.main import main\ntry:\n main(['fly', '--help'])\nexcept SystemExit: pass\n"
            "print('open3d' in sys.modules, 'pxr' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "Shipped presets" in out and out.strip().endswith("False False")
