"""trajectory.csv: fixed columns and formatting, round trip, and the reader's error messages."""

from __future__ import annotations

import numpy as np
import pytest

from uasim.flightsim.trajectory import TRAJECTORY_COLUMNS, read_trajectory_csv, write_trajectory_csv
from uasim.errors import InputError


def sample(n=4):
    t = np.arange(n) * 0.05
    return {
        "t_s": t, "x_m": 15.0 * t, "y_m": np.full(n, -2.5), "z_m": np.full(n, 10.0), "psi_rad": np.full(n, -0.0),
        "phi_rad": np.linspace(0, 0.5, n), "gamma_rad": np.zeros(n), "v_mps": np.full(n, 15.0),
        "power_w": np.full(n, 101.23456), "sensor_power_w": np.full(n, 8.4), "energy_j": 532800.0 - 100 * t,
    }


def test_header_and_fixed_formatting(tmp_path):
    path = write_trajectory_csv(tmp_path / "trajectory.csv", sample(2))
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(TRAJECTORY_COLUMNS)
    assert lines[0] == "t_s,x_m,y_m,z_m,psi_rad,phi_rad,gamma_rad,v_mps,power_w,sensor_power_w,energy_j"
    # -0.0 is written as 0.000000: equal runs give equal bytes.
    assert lines[1] == "0.000,0.000,-2.500,10.000,0.000000,0.000000,0.000000,15.0000,101.235,8.400,532800.000"
    assert lines[2].startswith("0.050,0.750,")
    assert len(lines) == 3


def test_round_trip(tmp_path):
    data = sample()
    back = read_trajectory_csv(write_trajectory_csv(tmp_path / "t.csv", data))
    assert set(back) == set(TRAJECTORY_COLUMNS)
    for name in TRAJECTORY_COLUMNS:
        np.testing.assert_allclose(back[name], data[name], atol=1e-3)


def test_reader_needs_only_pose_columns(tmp_path):
    path = tmp_path / "minimal.csv"
    path.write_text("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,10,0\n1,15,0,10,0.1\n")
    back = read_trajectory_csv(path)
    np.testing.assert_array_equal(back["phi_rad"], [0.0, 0.0])
    np.testing.assert_array_equal(back["gamma_rad"], [0.0, 0.0])
    np.testing.assert_array_equal(back["x_m"], [0.0, 15.0])


@pytest.mark.parametrize(
    "text, match",
    [
        ("t_s,x_m,y_m,psi_rad\n0,0,0,0\n", r"lacks column 'z_m'; required: t_s, x_m, y_m, z_m, psi_rad"),
        ("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,10,0\n0.1,abc,0,10,0\n", r"row 2 of .*: x_m is not a number: 'abc'"),
        ("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,10,0\n1,0,0,10,0\n1,0,0,10,0\n", r"time must strictly increase .*: row 3 has t_s 1.0 after 1.0 in row 2"),
        ("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,10,0\n0.5,0,0,10\n", r"row 2 of .* has 4 values, the header has 5"),
        ("t_s,x_m,y_m,z_m,psi_rad\n0,0,0,nan,0\n", r"row 1 of .*: z_m must be finite, got 'nan'"),
        ("", r"is empty; it needs a header with t_s, x_m, y_m, z_m, psi_rad"),
    ],
)
def test_reader_errors_name_the_problem(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        read_trajectory_csv(path)


def test_missing_file_and_bad_writes(tmp_path):
    with pytest.raises(InputError, match=r"trajectory file '.*nope\.csv' does not exist"):
        read_trajectory_csv(tmp_path / "nope.csv")
    data = sample()
    del data["energy_j"]
    with pytest.raises(InputError, match=r"trajectory lacks column 'energy_j'"):
        write_trajectory_csv(tmp_path / "t.csv", data)
    short = sample()
    short["x_m"] = short["x_m"][:2]
    with pytest.raises(InputError, match=r"column 'x_m' has 2 rows, 't_s' has 4"):
        write_trajectory_csv(tmp_path / "t.csv", short)
    with pytest.raises(InputError, match=r"output folder '.*missing' does not exist"):
        write_trajectory_csv(tmp_path / "missing" / "t.csv", sample())
    assert not list(tmp_path.glob("*.csv"))  # nothing half-written
