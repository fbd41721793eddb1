"""``uasim sensors list``: every preset with type, key parameters, mass and power."""

from __future__ import annotations

import json

LIDARS = {"generic-2d", "generic-2d-5deg", "hokuyo-utm-30lx", "livox-mid40", "ouster-os1-64", "velodyne-vlp16"}


def test_list_json_has_every_preset(run_cli):
    from uasim.scenes.sensors import all_presets

    res = run_cli("sensors", "list", "--json")
    assert res.code == 0, res.err
    rows = json.loads(res.out)
    names = [r["name"] for r in rows]
    assert names == [c.name for c in all_presets()] and LIDARS <= set(names)
    by_name = {r["name"]: r for r in rows}
    vlp = by_name["velodyne-vlp16"]
    assert (vlp["type"], vlp["mass_kg"], vlp["power_w"], vlp["rate_hz"]) == ("lidar", 0.83, 8.0, 10.0)
    assert vlp["parameters"]["channels"] == 16 and vlp["parameters"]["range_m"] == [0.5, 100.0]
    assert by_name["livox-mid40"]["parameters"]["pattern"] == "rosette"
    for row in rows:
        assert row["mass_kg"] >= 0 and row["power_w"] >= 0 and row["type"]


def test_list_table(run_cli):
    res = run_cli("sensors", "list")
    assert res.code == 0, res.err
    lines = res.out.strip().splitlines()
    assert lines[0].split()[:5] == ["name", "type", "mass_kg", "power_w", "rate_hz"]
    rows = {line.split()[0]: line for line in lines[1:]}
    assert LIDARS <= set(rows)
    assert "horizontal_resolution_deg=5" in rows["generic-2d-5deg"]
    assert rows["hokuyo-utm-30lx"].split()[1:4] == ["lidar", "0.37", "8.4"]


def test_unknown_subcommand_is_a_usage_error(run_cli):
    res = run_cli("sensors", "show")
    assert res.code == 2 and res.err.startswith("uasim: error: ")


def test_list_json_fields_are_every_field_and_match_the_preset_files(run_cli):
    """Every field is listed (realism settings too), and every value written in a preset file is the
    value listed; the rest are the config defaults."""
    import dataclasses
    import tomllib
    from pathlib import Path

    import uasim.flightsim
    import uasim.scenes
    from uasim.scenes.sensors import all_presets

    rows = {r["name"]: r for r in json.loads(run_cli("sensors", "list", "--json").out)}
    for config in all_presets():
        fields = rows[config.name]["fields"]
        assert set(fields) == {f.name for f in dataclasses.fields(config)}
    vlp = rows["velodyne-vlp16"]["fields"]
    for key in ("beam_divergence_mrad", "subrays", "returns", "min_return_intensity", "dropout_rate"):
        assert key in vlp
    folders = [Path(p.__file__).parent / "data" / "sensors" for p in (uasim.scenes, uasim.flightsim)]
    files = [f for folder in folders for f in sorted(folder.glob("*.toml"))]
    assert {f.stem for f in files} == set(rows)
    for path in files:
        written = tomllib.loads(path.read_text())
        listed = rows[path.stem]["fields"]
        for key, value in written.items():
            if key != "preset":  # 1 == 1.0 in Python, so integer TOML values compare with float fields
                assert rows[path.stem]["fields"][key] == value, (path.name, key)
