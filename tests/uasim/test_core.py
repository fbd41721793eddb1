"""The shared core: config checks, TOML-to-dataclass, atomic output, frames."""

import math
import os
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pytest

from uasim.config import check_choice, check_positive, check_range, from_mapping, load_toml
from uasim.errors import InputError
from uasim.fileio import atomic_dir, atomic_path
from uasim.frames import rotation_from_ypr, world_from_body


@dataclass(frozen=True)
class _Cfg:
    rate_hz: float = 10.0
    mode: Literal["a", "b"] = "a"
    xyz_m: tuple[float, ...] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        check_positive("rate_hz", self.rate_hz)


def test_from_mapping_coerces_and_names_errors():
    cfg = from_mapping(_Cfg, {"rate_hz": 5, "xyz_m": [1, 2, 3]})
    assert cfg.rate_hz == 5.0 and isinstance(cfg.rate_hz, float) and cfg.xyz_m == (1.0, 2.0, 3.0)
    with pytest.raises(InputError, match="unknown key 'rat_hz' in s.toml; allowed keys: mode, rate_hz, xyz_m"):
        from_mapping(_Cfg, {"rat_hz": 1}, source="s.toml")
    with pytest.raises(InputError, match="rate_hz must be float, got 'fast'"):
        from_mapping(_Cfg, {"rate_hz": "fast"})
    with pytest.raises(InputError, match="rate_hz must be > 0, got -1"):
        from_mapping(_Cfg, {"rate_hz": -1})
    with pytest.raises(InputError, match="unknown mode 'c'; choose one of: a, b"):
        from_mapping(_Cfg, {"mode": "c"})
    assert from_mapping(_Cfg, {"rate_hz": 2.0}, rate_hz=3.0, mode=None).rate_hz == 3.0


@dataclass(frozen=True)
class _Required:
    mass_kg: float
    span_m: float
    name: str = "x"


def test_from_mapping_names_missing_keys():
    with pytest.raises(InputError, match=r"a.toml is missing required key\(s\): span_m"):
        from_mapping(_Required, {"mass_kg": 1.0}, source="a.toml")


def test_checks():
    assert check_range("x", 0.5, 0, 1) == 0.5
    with pytest.raises(InputError, match=r"x must satisfy 0 < x <= 1, got 0"):
        check_range("x", 0, 0, 1, lo_open=True)
    with pytest.raises(InputError, match="must be finite"):
        check_positive("x", math.inf)
    with pytest.raises(InputError, match="must be a number"):
        check_positive("x", "a")
    assert check_choice("k", "a", ["a"]) == "a"


def test_load_toml_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_toml(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = \n")
    with pytest.raises(InputError, match="is not valid TOML"):
        load_toml(bad)


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".txt"
        tmp.write_text("whole")
    assert target.read_text() == "whole" and len(list(tmp_path.iterdir())) == 1


def test_atomic_dir(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        with atomic_dir(out) as tmp:
            (tmp / "a.txt").write_text("x")
            raise RuntimeError
    assert list(tmp_path.iterdir()) == []
    with atomic_dir(out) as tmp:
        (tmp / "sub").mkdir()
        (tmp / "sub" / "b.txt").write_text("y")
    assert (out / "sub" / "b.txt").read_text() == "y" and len(list(tmp_path.iterdir())) == 1


def test_frames_conventions():
    # Yaw counter-clockwise from east; pitch nose up; roll toward +yaw lowers the left (+y) wing.
    np.testing.assert_allclose(rotation_from_ypr(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(rotation_from_ypr(0, np.pi / 6) @ [1, 0, 0], [np.cos(np.pi / 6), 0, 0.5], atol=1e-12)
    left_wing = rotation_from_ypr(0, 0, np.radians(30)) @ [0, 1, 0]
    assert left_wing[2] < 0
    T = world_from_body(1, 2, 3, 0.3, 0.2, 0.1)
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    batch = world_from_body(np.zeros(5), 0, 0, np.linspace(0, 1, 5))
    assert batch.shape == (5, 4, 4)


def test_atomic_files_get_ordinary_permissions(tmp_path):
    import os

    target = tmp_path / "f.txt"
    with atomic_path(target) as tmp:
        tmp.write_text("x")
    mask = os.umask(0)
    os.umask(mask)
    assert (target.stat().st_mode & 0o777) == (0o666 & ~mask)


# -- seeds, number formatting, bounds ---------------------------------------------------------------
def test_check_seed_takes_what_int64_stores():
    from uasim.config import MAX_SEED, check_seed

    assert check_seed("seed", 0) == 0 and check_seed("seed", np.int64(7)) == 7 and check_seed("seed", MAX_SEED) == MAX_SEED
    for bad, shown in [(2**63, "9223372036854775808"), (-1, "-1"), (10**29, r"1\.00000e\+29"), (True, "True"),
                       (1.0, r"1\.0"), ("3", "'3'")]:
        with pytest.raises(InputError, match=rf"seed must be an integer with 0 <= seed < 2\*\*63, got {shown}$"):
            check_seed("seed", bad)
    with pytest.raises(InputError, match=r"root_seed in s\.toml must be an integer with 0 <= root_seed < 2\*\*63"):
        check_seed("root_seed", -1, source="s.toml")


def test_messages_show_numbers_readably():
    from uasim.config import check_finite, format_value

    assert format_value(1e308) == "1e+308" and format_value(np.float64(0.5)) == "0.5" and format_value(np.int32(3)) == "3"
    assert format_value(10**300) == "1.00000e+300" and format_value(-(10**30)) == "-1.00000e+30"
    assert format_value(True) == "True" and format_value("a") == "'a'"
    with pytest.raises(InputError, match=r"^x must be finite, got 1\.00000e\+400$"):
        check_finite("x", 10**400)  # beyond float range: named, not an OverflowError
    with pytest.raises(InputError, match=r"^x must be > 0, got -2\.5$"):
        check_positive("x", np.float64(-2.5))
    with pytest.raises(InputError, match=r"^x must satisfy 1e-05 <= x <= 1\.0, got 1e-09$"):
        check_range("x", 1e-9, 1e-5, 1.0)


def test_check_inside_bounds_names_the_first_point_outside():
    from uasim.config import check_inside_bounds

    check_inside_bounds([[0.0, 0.0, 99.0], [10.0, -10.0, 0.0]], (-10, -10, 0, 10, 10, 5), lambda i: f"p{i}")
    with pytest.raises(InputError, match=r"^p1 \(11\.0, 0\.0, 2\.0\) is outside the scene bounds "
                                         r"\[-10, -10, 10, 10\] \(xmin, ymin, xmax, ymax in m\)$"):
        check_inside_bounds([[0, 0, 0], [11, 0, 2], [50, 0, 0]], (-10, -10, 10, 10), lambda i: f"p{i}")


# -- memory estimates -------------------------------------------------------------------------------
def test_available_memory_from_meminfo_else_physical_else_unknown(monkeypatch, tmp_path):
    from uasim import memory

    have = memory.available_bytes()
    assert have is not None and have > 0  # Linux: /proc/meminfo MemAvailable
    monkeypatch.setattr(memory, "_MEMINFO", str(tmp_path / "missing"))
    physical = memory.available_bytes()
    assert physical == os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")

    def no_sysconf(name):
        raise ValueError(name)

    monkeypatch.setattr(memory.os, "sysconf", no_sysconf)
    assert memory.available_bytes() is None
    assert memory.check_fits("x", 1e30, "rays", 100.0, "less") == 1e32  # unknown memory: no check


def test_check_fits_gives_estimate_limit_and_hint(monkeypatch):
    from uasim import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 18 * 2**30)
    assert memory.check_fits("a scan", 1e6, "rays", 200.0, "raise it") == 2e8
    with pytest.raises(InputError, match=r"^lidar 'v': a scan needs about 27 GiB \(3\.6e9 rays\), more than the 18 GiB "
                                         r"this machine has available; raise horizontal_resolution_deg$"):
        memory.check_fits("lidar 'v': a scan", 3.6e9, "rays", 8.0, "raise horizontal_resolution_deg")
    assert [memory.format_bytes(b) for b in (512, 1536, 27 * 2**30, 5 * 2**40)] == ["512 bytes", "1.5 KiB", "27 GiB", "5 TiB"]


def test_numba_keeps_the_openmp_layer_when_it_reloads_its_config(monkeypatch):
    """numba rereads its config from the environment before a compile once a NUMBA_ variable changed;
    the layer must stay OpenMP (else it probes an old TBB and warns on stderr)."""
    from uasim._numba import numba

    assert numba.config.THREADING_LAYER == "omp"
    monkeypatch.setenv("NUMBA_DEBUG_CACHE", "0")
    numba.core.config.reload_config()
    assert numba.config.THREADING_LAYER == "omp"
    monkeypatch.undo()
    numba.core.config.reload_config()
