"""The aircraft description: geometry, aerodynamics, battery and flight limits, read from TOML.

An :class:`Aircraft` holds exactly the quantities the paper's point-mass model (eqs. 2-11) needs. Its
``mass_kg`` excludes the sensor suite: the sensors are a design variable, so their mass is added by the
caller (``total_mass_kg``) and their power enters the power model as ``P_sensor``.

Shipped aircraft live in ``flightsim/data/aircraft/<name>.toml``; :func:`load_aircraft` takes either
such a name or a path to a TOML file. Keys are the field names below; unknown keys and mistyped values
are errors that name the key.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.config import check_positive, check_range, from_mapping, load_toml
from uasim.errors import InputError

__all__ = ["MAX_AIRSPEED_MPS", "Aircraft", "check_airspeed_mps", "list_aircraft", "load_aircraft"]

J_PER_WH = 3600.0
# Highest airspeed a config may ask for, m/s. The point-mass model takes the air as incompressible,
# which holds below about Mach 0.3 (100 m/s at sea level); small UAS cruise at 10 to 40 m/s.
MAX_AIRSPEED_MPS = 100.0


@dataclass(frozen=True, kw_only=True)
class Aircraft:
    """A small fixed-wing aircraft for the point-mass model (SI units; angles in degrees where named).

    Attributes:
        name: label used in reports (defaults to the TOML file's stem).
        mass_kg: take-off mass without the sensor suite, kg (airframe, propulsion, battery, autopilot).
        wing_area_m2: reference wing area S, m^2.
        aspect_ratio: wing aspect ratio AR = b^2 / S.
        oswald_efficiency: Oswald span efficiency e0, 0 < e0 <= 1.
        cd0: zero-lift (parasitic) drag coefficient C_D0.
        cl_max: maximum lift coefficient; flying above it is a stall.
        battery_wh: usable battery energy at take-off, watt-hours.
        reserve_fraction: fraction of ``battery_wh`` that must remain at landing, 0 <= f < 1.
        max_bank_deg: bank-angle limit of the guidance, degrees, 0 < phi_max < 90.
        airspeed_mps: cruise (commanded) true airspeed, m/s, 0 < v <= 100 (:data:`MAX_AIRSPEED_MPS`).
        propulsive_efficiency: eta in P = v T / eta, 0 < eta <= 1 (1 reproduces the paper's eq. 7).
    """

    name: str = "aircraft"
    mass_kg: float
    wing_area_m2: float
    aspect_ratio: float
    oswald_efficiency: float
    cd0: float
    cl_max: float
    battery_wh: float
    reserve_fraction: float
    max_bank_deg: float
    airspeed_mps: float
    propulsive_efficiency: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"name must be a non-empty string, got {self.name!r}")
        checked = {
            "mass_kg": check_positive("mass_kg", self.mass_kg),
            "wing_area_m2": check_positive("wing_area_m2", self.wing_area_m2),
            "aspect_ratio": check_positive("aspect_ratio", self.aspect_ratio),
            "oswald_efficiency": check_range("oswald_efficiency", self.oswald_efficiency, 0.0, 1.0, lo_open=True),
            "cd0": check_positive("cd0", self.cd0),
            "cl_max": check_positive("cl_max", self.cl_max),
            "battery_wh": check_positive("battery_wh", self.battery_wh),
            "reserve_fraction": check_range("reserve_fraction", self.reserve_fraction, 0.0, 1.0, hi_open=True),
            "max_bank_deg": check_range("max_bank_deg", self.max_bank_deg, 0.0, 90.0, lo_open=True, hi_open=True),
            "airspeed_mps": check_airspeed_mps("airspeed_mps", self.airspeed_mps),
            "propulsive_efficiency": check_range(
                "propulsive_efficiency", self.propulsive_efficiency, 0.0, 1.0, lo_open=True
            ),
        }
        for key, value in checked.items():  # store plain floats (ints from Python callers are fine)
            object.__setattr__(self, key, value)

    # -- derived quantities -------------------------------------------------------------------------
    @property
    def span_m(self) -> float:
        """Wing span b = sqrt(AR S), metres."""
        return math.sqrt(self.aspect_ratio * self.wing_area_m2)

    @property
    def induced_drag_factor(self) -> float:
        """k = 1 / (pi AR e0) of the drag polar C_D = C_D0 + k C_L^2 (eq. 11)."""
        return 1.0 / (math.pi * self.aspect_ratio * self.oswald_efficiency)

    @property
    def battery_j(self) -> float:
        """Battery energy in joules (``battery_wh`` * 3600)."""
        return self.battery_wh * J_PER_WH

    @property
    def reserve_j(self) -> float:
        """Energy that must remain on board, joules (``reserve_fraction`` * ``battery_j``)."""
        return self.reserve_fraction * self.battery_j

    @property
    def max_bank_rad(self) -> float:
        """Bank-angle limit in radians."""
        return math.radians(self.max_bank_deg)

    def turn_radius_m(self, airspeed_mps: float | None = None, bank_rad: float | None = None) -> float:
        """Radius of a level coordinated turn, v^2 / (g tan(phi)), metres.

        Defaults: the cruise ``airspeed_mps`` and the bank limit ``max_bank_deg``.
        """
        v = self.airspeed_mps if airspeed_mps is None else check_airspeed_mps("airspeed_mps", airspeed_mps)
        phi = self.max_bank_rad if bank_rad is None else float(bank_rad)
        if not 0.0 < abs(phi) < math.pi / 2:
            raise InputError(f"bank_rad must satisfy 0 < |bank_rad| < pi/2, got {bank_rad!r}")
        return v * v / (G0_MPS2 * math.tan(abs(phi)))

    def stall_speed_mps(self, total_mass_kg: float, rho_kg_m3: float, bank_rad: float = 0.0) -> float:
        """Stall speed sqrt(2 m g / (rho S cl_max cos(phi))) in m/s for a level turn at bank ``bank_rad``.

        ``total_mass_kg`` includes the sensors; ``rho_kg_m3`` is the air density.
        """
        m = check_positive("total_mass_kg", total_mass_kg)
        rho = check_positive("rho_kg_m3", rho_kg_m3)
        if not abs(float(bank_rad)) < math.pi / 2:
            raise InputError(f"bank_rad must satisfy |bank_rad| < pi/2, got {bank_rad!r}")
        cos_phi = math.cos(float(bank_rad))
        # sqrt(m) apart, so an absurd mass gives a finite (absurd) speed rather than overflowing
        return math.sqrt(2.0 * G0_MPS2 / (rho * self.wing_area_m2 * self.cl_max * cos_phi)) * math.sqrt(m)

    def check_airspeed(self, total_mass_kg: float, rho_kg_m3: float) -> None:
        """Raise InputError unless ``airspeed_mps`` is above the level-flight stall speed at this mass."""
        v_stall = self.stall_speed_mps(total_mass_kg, rho_kg_m3)
        if self.airspeed_mps <= v_stall:
            raise InputError(
                f"airspeed_mps {self.airspeed_mps!r} is below the stall speed {v_stall:.4g} m/s for total "
                f"mass {float(total_mass_kg):.6g} kg (air density {float(rho_kg_m3):.4g} kg/m^3, "
                f"cl_max {self.cl_max!r}); choose airspeed_mps > {v_stall:.4g}"
            )


def check_airspeed_mps(name: str, value: float) -> float:
    """Return ``value`` as float; raise unless 0 < value <= :data:`MAX_AIRSPEED_MPS` (m/s)."""
    return check_range(name, value, 0.0, MAX_AIRSPEED_MPS, lo_open=True)


# -- files ------------------------------------------------------------------------------------------
def _shipped_dir():
    return resources.files("uasim.flightsim") / "data" / "aircraft"


def list_aircraft() -> list[str]:
    """Names of the shipped aircraft (``flightsim/data/aircraft/*.toml``), sorted."""
    return sorted(p.name[: -len(".toml")] for p in _shipped_dir().iterdir() if p.name.endswith(".toml"))


def _looks_like_path(value: str | os.PathLike) -> bool:
    text = os.fspath(value)
    return isinstance(value, os.PathLike) or text.endswith(".toml") or os.sep in text or "/" in text


def load_aircraft(name_or_path: str | os.PathLike = "default") -> Aircraft:
    """Load an :class:`Aircraft` from a TOML file path or the name of a shipped aircraft.

    Without a ``name`` key the aircraft is named after the file's stem. Unknown names, unknown keys,
    mistyped values and out-of-range values raise :class:`~uasim.errors.InputError` naming them.
    """
    if _looks_like_path(name_or_path) or Path(os.fspath(name_or_path)).is_file():
        path = Path(os.fspath(name_or_path))
        return _from_file(path, source=str(path))
    name = os.fspath(name_or_path)
    shipped = list_aircraft()
    if name not in shipped:
        raise InputError(
            f"unknown aircraft {name!r}; choose one of: {', '.join(shipped)} (or give a path to a .toml file)"
        )
    with resources.as_file(_shipped_dir() / f"{name}.toml") as path:
        return _from_file(Path(path), source=f"aircraft file {name}.toml")


def _from_file(path: Path, *, source: str) -> Aircraft:
    data = load_toml(path)
    data.setdefault("name", path.stem)
    return from_mapping(Aircraft, data, source=source)


def aircraft_fields(aircraft: Aircraft) -> dict[str, object]:
    """The aircraft's fields as a plain dict (for ``summary.json``)."""
    return {f.name: getattr(aircraft, f.name) for f in fields(aircraft)}
