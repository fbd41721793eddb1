"""Bad input as a new user types it: one line on stderr naming the value, exit 2, nothing left behind.

Every case runs the real command line in-process with stdout and stderr captured at the file
descriptors (``run_cli_fd``: USD writes its warnings from C++ straight to fd 2, past ``sys.stderr``).
The machine is made to report 1 GiB of available memory, so the memory checks give the same answer
everywhere and never let a test try the allocation.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from uasim import memory

FLIGHTSIM_DATA = Path(__file__).resolve().parents[2] / "flightsim" / "data"
BIG_SEED = str(2**63)
HUGE_SEED = "123456789012345678901234567890"


@pytest.fixture(autouse=True)
def one_gib_machine(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 2**30)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The inputs the cases name, made once: a small scene, sensor, aircraft, mission, trajectory,
    sweep and broken mesh files, and USD stages whose subLayers or references are broken."""
    import trimesh
    from pxr import Sdf, Usd, UsdGeom, UsdUtils

    d = tmp_path_factory.mktemp("inputs")
    box = trimesh.creation.box(extents=(20.0, 20.0, 4.0))
    box.export(d / "room.obj")
    (d / "bad-face.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n")
    (d / "notes.txt").write_text("hello, not a USD file\n")
    (d / "fine-lidar.toml").write_text('preset = "velodyne-vlp16"\nhorizontal_resolution_deg = 1e-7\n')
    (d / "huge-camera.toml").write_text('type = "camera"\nwidth_px = 16384\nheight_px = 16384\n')
    aircraft = (FLIGHTSIM_DATA / "aircraft" / "default.toml").read_text()
    (d / "fast.toml").write_text(aircraft.replace("airspeed_mps = 15.0", "airspeed_mps = 1e6"))
    (d / "heavy.toml").write_text(aircraft.replace("mass_kg = 3.364", "mass_kg = 1e308"))
    mission = (FLIGHTSIM_DATA / "missions" / "default.toml").read_text()
    (d / "fast-mission.toml").write_text(mission + "\nairspeed_mps = 1e6\n")
    (d / "far.csv").write_text("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,1,0\n1,2,0,1,0\n2,5000,0,1,0\n")
    (d / "seed-sweep.toml").write_text(
        f'name = "s"\nroot_seed = {BIG_SEED}\n[base]\nsensors = ["mems-imu", "generic-2d"]\n'
        '[[factors]]\npath = "forest.density_per_m2"\nlevels = [0.0003, 0.001]\n')

    def stage(name: str, *, sublayer: str | None = None, reference: str | None = None) -> None:
        quiet = UsdUtils.CoalescingDiagnosticDelegate()  # noqa: F841 - USD warns of the broken arc as it is made
        s = Usd.Stage.CreateNew(str(d / name))
        UsdGeom.SetStageUpAxis(s, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(s, 1.0)
        UsdGeom.Cube.Define(s, "/World/Box").CreateSizeAttr(4.0)
        if sublayer is not None:
            s.GetRootLayer().subLayerPaths.append(sublayer)
        if reference is not None:
            s.DefinePrim("/World/Ref").GetReferences().AddReference(Sdf.Reference(reference, "/Thing"))
        s.GetRootLayer().Save()

    stage("sub-missing.usda", sublayer="./missing.usda")
    stage("sub-text.usda", sublayer="./notes.txt")
    stage("sub-passwd.usda", sublayer="/etc/passwd")
    stage("ref-missing.usda", reference="./missing-ref.usda")
    return d


SCAN = ("--pose", "0,0,1,0", "--sensor", "generic-2d")

# (id, command arguments with {d} for the inputs folder and {o} for the output, what the line must say).
CASES = [
    # 1. seeds
    ("forest-seed-30-digits", ["forest", "generate", "--size", "100", "100", "--seed", HUGE_SEED, "-o", "{o}.usda"],
     r"seed must be an integer with 0 <= seed < 2\*\*63, got 1\.23456e\+29"),
    ("forest-seed-2**63", ["forest", "generate", "--size", "100", "100", "--seed", BIG_SEED, "-o", "{o}.usda"],
     rf"seed must be an integer with 0 <= seed < 2\*\*63, got {BIG_SEED}"),
    ("fly-seed-2**63", ["fly", "--seed", BIG_SEED, "--quiet", "-o", "{o}"],
     rf"seed must be an integer with 0 <= seed < 2\*\*63, got {BIG_SEED}"),
    ("fly-forest-seed-2**63", ["fly", "--forest-seed", BIG_SEED, "--quiet", "-o", "{o}"],
     rf"forest_seed must be an integer with 0 <= forest_seed < 2\*\*63, got {BIG_SEED}"),
    ("render-seed-2**63", ["render", "{d}/room.obj", *SCAN, "--seed", BIG_SEED, "-o", "{o}"],
     rf"--seed must be an integer with 0 <= --seed < 2\*\*63, got {BIG_SEED}"),
    ("sweep-root-seed-2**63", ["sweep", "run", "{d}/seed-sweep.toml", "--quiet", "-o", "{o}"],
     rf"root_seed in .*seed-sweep.toml must be an integer with 0 <= root_seed < 2\*\*63, got {BIG_SEED}"),
    # 2. memory, before allocating
    ("render-lidar-1e-7-deg", ["render", "{d}/room.obj", "--pose", "0,0,1,0", "--sensor", "{d}/fine-lidar.toml", "-o", "{o}"],
     r"lidar 'fine-lidar': a scan needs about 57 TiB \(4e11 rays\), more than the 1 GiB this machine has "
     r"available; raise horizontal_resolution_deg, or lower channels or subrays"),
    ("fly-lidar-1e-7-deg", ["fly", "--sensor", "{d}/fine-lidar.toml", "--quiet", "-o", "{o}"],
     r"lidar 'fine-lidar': a scan needs about 57 TiB \(4e11 rays\), more than the 1 GiB"),
    ("render-camera-16384-px", ["render", "{d}/room.obj", "--pose", "0,0,1,0", "--sensor", "{d}/huge-camera.toml", "-o", "{o}"],
     r"camera 'huge-camera' \(16384x16384 px\): a frame needs about 45 GiB \(2\.7e8 pixels\), more than the 1 GiB "
     r"this machine has available; lower width_px and height_px"),
    ("forest-5e6-trees", ["forest", "generate", "--size", "10000", "10000", "--density", "0.05", "-o", "{o}.usda"],
     r"a forest of 10000 m x 10000 m at 0\.05 trees/m\^2 needs about 1\.6 GiB \(5e6 trees\), more than the 1 GiB"),
    ("forest-1e10-trees", ["forest", "generate", "--size", "100000", "100000", "--density", "1", "-o", "{o}.usda"],
     r"needs about 3\.2 TiB \(1e10 trees\)"),
    # 3. USD files that pull in other files
    *[(f"{cmd}-{name}", args, message) for name, message in [
        ("sub-missing", r"cannot open scene '.*sub-missing.usda': sublayer './missing.usda' of layer '.*sub-missing.usda' "
                        r"does not exist"),
        ("sub-text", r"sublayer './notes.txt' of layer '.*sub-text.usda' is not a USD file"),
        ("sub-passwd", r"sublayer '/etc/passwd' of layer '.*sub-passwd.usda' is not a USD file"),
        ("ref-missing", r"reference './missing-ref.usda' on prim /World/Ref in layer '.*ref-missing.usda' does not exist"),
    ] for cmd, args in [
        ("scene-info", ["scene", "info", f"{{d}}/{name}.usda"]),
        ("render", ["render", f"{{d}}/{name}.usda", *SCAN, "-o", "{o}"]),
        ("fly", ["fly", "--scene", f"{{d}}/{name}.usda", "--quiet", "-o", "{o}"]),
    ]],
    # 4. accepted when it should not be
    ("pose-5-numbers", ["render", "{d}/room.obj", "--pose", "1,2,3,4,5", "--sensor", "generic-2d", "-o", "{o}"],
     r"--pose must be X,Y,Z,YAW_DEG\[,PITCH_DEG,ROLL_DEG\] numbers, got '1,2,3,4,5' \(5 numbers; give 4 or 6\)"),
    ("pose-far-outside", ["render", "{d}/room.obj", "--pose", "1e6,0,1,0", "--sensor", "generic-2d", "-o", "{o}"],
     r"pose \(1000000\.0, 0\.0, 1\.0\) is outside the scene bounds \[-10, -10, 10, 10\] \(xmin, ymin, xmax, ymax in m\)"),
    ("trajectory-far-outside", ["render", "{d}/room.obj", "--trajectory", "{d}/far.csv", "--rate", "2",
                                "--sensor", "generic-2d", "-o", "{o}"],
     r"pose at t = 1\.5 s \(2501\.0, 0\.0, 1\.0\) is outside the scene bounds \[-10, -10, 10, 10\]"),
    ("forest-density-5", ["forest", "generate", "--size", "100", "100", "--density", "5", "-o", "{o}.usda"],
     r"density_per_m2 must satisfy 1e-05 <= density_per_m2 <= 1\.0, got 5\.0"),
    ("forest-density-1e-9", ["forest", "generate", "--size", "100", "100", "--density", "1e-9", "-o", "{o}.usda"],
     r"density_per_m2 must satisfy 1e-05 <= density_per_m2 <= 1\.0, got 1e-09"),
    # 5. messages that named the wrong thing or were unreadable
    ("aircraft-airspeed-1e6", ["fly", "--aircraft", "{d}/fast.toml", "--quiet", "-o", "{o}"],
     r"airspeed_mps must satisfy 0\.0 < airspeed_mps <= 100\.0, got 1000000\.0"),
    ("mission-airspeed-1e6", ["fly", "--mission", "{d}/fast-mission.toml", "--quiet", "-o", "{o}"],
     r"airspeed_mps must satisfy 0\.0 < airspeed_mps <= 100\.0, got 1000000\.0"),
    ("aircraft-mass-1e308", ["fly", "--aircraft", "{d}/heavy.toml", "--quiet", "-o", "{o}"],
     r"below the stall speed [\d.e+]+ m/s of aircraft 'default' at total mass 1e\+308 kg"),
    ("render-malformed-obj", ["render", "{d}/bad-face.obj", *SCAN, "-o", "{o}"],
     r"cannot open scene '.*bad-face.obj': not a valid OBJ file \(a face refers to a vertex that the file does not have\)"),
    ("scene-info-malformed-obj", ["scene", "info", "{d}/bad-face.obj"],
     r"cannot open scene '.*bad-face.obj': not a valid OBJ file"),
]


@pytest.mark.parametrize(("args", "pattern"), [pytest.param(a, p, id=i) for i, a, p in CASES])
def test_bad_input_is_one_clear_line_exit_2_and_nothing_left(run_cli_fd, files, tmp_path, args, pattern):
    out_dir = tmp_path / "work"
    out_dir.mkdir()
    res = run_cli_fd(*[a.format(d=files, o=out_dir / "out") for a in args])
    assert res.code == 2, (res.code, res.out, res.err)
    lines = res.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("uasim: error: "), res.err
    for leak in ("Traceback", "pxrInternal", ".cpp", "Warning: in", "Error in '"):
        assert leak not in res.err, res.err
    assert not re.search(r"\d{25,}", res.err), res.err  # no 300-digit numbers
    assert re.search(pattern, lines[0]), lines[0]
    assert list(out_dir.iterdir()) == []


def test_scene_info_reads_mesh_files_that_render_takes(run_cli_fd, files):
    res = run_cli_fd("scene", "info", files / "room.obj", "--json")
    assert res.code == 0, res.err
    info = json.loads(res.out)
    assert info["triangles"] == 12 and info["trees"] == 0
    assert info["bounds_m"] == [-10.0, -10.0, 10.0, 10.0]
    assert info["classes"] == {"room.obj": 12}
    text = run_cli_fd("scene", "info", files / "room.obj").out
    assert "triangles 12" in text and "classes   room.obj 12" in text
