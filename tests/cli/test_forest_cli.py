"""``uasim forest generate`` and ``uasim scene info``, including every bad input."""

import json
import os
import subprocess
import sys

import pytest

from uasim.forestgen.usd import read_tree_table

SMALL = ["--size", "120", "80", "--density", "0.01"]


def test_generate_then_info(run_cli, tmp_path):
    out = tmp_path / "forest.usda"
    r = run_cli("forest", "generate", "-o", out, *SMALL, "--species", "conifer,palm", "--seed", "4")
    assert r.code == 0, r.err
    assert "trees" in r.out and "conifer" in r.out
    table = read_tree_table(out)
    r = run_cli("scene", "info", out, "--json")
    assert r.code == 0, r.err
    info = json.loads(r.out)
    assert info["trees"] == len(table) > 0
    assert set(info["species"]) == {"conifer", "palm"}
    assert info["bounds_m"] == [-60.0, -40.0, 60.0, 40.0]
    assert info["generator"]["seed"] == 4 and info["generator"]["density_per_m2"] == 0.01
    r = run_cli("scene", "info", out)
    assert r.code == 0 and "density" in r.out


def test_config_file_and_flags_win(run_cli, tmp_path):
    cfg = tmp_path / "forest.toml"
    cfg.write_text('size_m = [100, 100]\ndensity_per_m2 = 0.02\nprocess = "poisson"\nspecies = ["broadleaf"]\nseed = 9\n')
    out = tmp_path / "f.usdc"
    r = run_cli("forest", "generate", "-o", out, "--config", cfg, "--seed", "10")
    assert r.code == 0, r.err
    info = json.loads(run_cli("scene", "info", out, "--json").out)
    assert info["generator"]["process"] == "poisson"
    assert info["generator"]["seed"] == 10
    assert set(info["species"]) == {"broadleaf"}


@pytest.mark.parametrize(
    "args, message",
    [
        (["--density", "0"], "density_per_m2 must satisfy 1e-05 <= density_per_m2 <= 1.0, got 0.0"),
        (["--density", "-1"], "density_per_m2 must satisfy 1e-05 <= density_per_m2 <= 1.0, got -1.0"),
        (["--size", "0", "10"], "size_m width must be > 0, got 0"),
        (["--species", "oak"], "unknown species 'oak'"),
        (["--process", "strauss"], "unknown process 'strauss'; choose one of"),
        (["--density", "abc"], "'abc' is not a valid float"),
    ],
)
def test_bad_flags_one_line_exit_2_no_file(run_cli, tmp_path, args, message):
    out = tmp_path / "f.usda"
    r = run_cli("forest", "generate", "-o", out, *args)
    assert r.code == 2
    assert message in r.err
    assert len(r.err.strip().splitlines()) == 1
    assert "Traceback" not in r.err
    assert list(tmp_path.iterdir()) == []


def test_unknown_config_key(run_cli, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("densty = 0.01\n")
    r = run_cli("forest", "generate", "-o", tmp_path / "f.usda", "--config", cfg)
    assert r.code == 2 and "unknown key 'densty'" in r.err and "density_per_m2" in r.err
    cfg.write_text("density_per_m2 = [\n")
    r = run_cli("forest", "generate", "-o", tmp_path / "f.usda", "--config", cfg)
    assert r.code == 2 and "is not valid TOML" in r.err
    r = run_cli("forest", "generate", "-o", tmp_path / "f.usda", "--config", tmp_path / "none.toml")
    assert r.code == 2 and "does not exist" in r.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


@pytest.mark.parametrize("args", [
    ["forest", "generate", "-o", "{ro}/f.usda", *SMALL],
    ["fly", "--quiet", "-o", "{ro}/run"],
    ["render", "{scene}", "--pose", "0,0,1,0", "--sensor", "generic-2d", "-o", "{ro}/scans"],
])
def test_unwritable_output_folder_is_refused_before_any_work(tmp_path, args):
    """A read-only output place (a real read-only mount where possible, so root is refused too)."""
    import subprocess
    import sys

    import trimesh

    from tests.readonly import read_only_runner

    ro = tmp_path / "ro"
    ro.mkdir()
    trimesh.creation.box(extents=(4.0, 4.0, 4.0)).export(tmp_path / "box.obj")
    prefix, _ = read_only_runner(ro)
    cmd = [*prefix, sys.executable, "-m", "uasim.cli.main",
           *(a.format(ro=ro, scene=tmp_path / "box.obj") for a in args)]
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "UASIM_TEST_RO": str(ro)}, timeout=300)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [f"uasim: error: output folder '{ro}' is not writable"]
    assert list(ro.iterdir()) == []


def test_unwritable_output(run_cli, tmp_path):
    r = run_cli("forest", "generate", "-o", tmp_path / "missing" / "f.usda", *SMALL)
    assert r.code == 2 and "does not exist" in r.err
    r = run_cli("forest", "generate", "-o", tmp_path, *SMALL)
    assert r.code == 2
    r = run_cli("forest", "generate", "-o", tmp_path / "f.txt", *SMALL)
    assert r.code == 2 and "must end in one of" in r.err
    assert list(tmp_path.iterdir()) == []


def test_scene_info_bad_files(run_cli, tmp_path):
    r = run_cli("scene", "info", tmp_path / "none.usda")
    assert r.code == 2 and "does not exist" in r.err
    bad = tmp_path / "bad.usdc"
    bad.write_bytes(b"\x00garbage" * 10)
    r = run_cli("scene", "info", bad)
    assert r.code == 2 and "cannot open scene" in r.err and len(r.err.strip().splitlines()) == 1


def test_console_script_help_is_fast_and_lazy():
    code = "import sys; from uasim.cli.main import cli; import click; " \
           "sys.argv=['uasim','--help']\ntry:\n cli.main(prog_name='uasim')\nexcept SystemExit: pass\n" \
           "print('open3d' in sys.modules, 'pxr' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().endswith("False False")
