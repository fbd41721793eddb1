"""Memory estimates checked before a big allocation, so a request that cannot fit is refused by name.

A LIDAR scan, a camera frame and a generated forest each need memory in proportion to one count (rays,
pixels, trees). Each of those modules states its bytes per unit, measured on its own pipeline, and
calls :func:`check_fits` before it allocates: a request larger than the memory this machine has
available raises :class:`~uasim.errors.InputError` with the estimate, the limit and what to change,
instead of a ``MemoryError`` or the kernel's out-of-memory kill minutes later.

Available memory is ``MemAvailable`` of ``/proc/meminfo`` (Linux: free memory plus what the kernel
can reclaim), else the physical memory from ``os.sysconf``; where neither is known the check is skipped.
"""

from __future__ import annotations

import os

from uasim.errors import InputError

__all__ = ["available_bytes", "check_fits", "format_bytes"]

_UNITS = ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")
_MEMINFO = "/proc/meminfo"


def available_bytes() -> int | None:
    """Bytes of memory this machine can give a new allocation now; None when it cannot be told."""
    try:
        with open(_MEMINFO, encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # the kernel writes kB (KiB)
    except (OSError, ValueError, IndexError):
        pass
    try:
        pages, page_size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None
    return pages * page_size if pages > 0 and page_size > 0 else None


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units, two significant digits at most: ``27 GiB``, ``1.5 MiB``."""
    value, unit = float(n), 0
    while value >= 1024 and unit < len(_UNITS) - 1:
        value /= 1024
        unit += 1
    text = f"{value:.2g}" if value < 10 else f"{value:.0f}"
    return f"{text} {_UNITS[unit]}"


def _format_count(n: float) -> str:
    """A count as ``35,000`` below 100,000 and as ``3.6e9`` above."""
    if n < 1e5:
        return f"{n:,.0f}"
    mantissa, exponent = f"{n:.1e}".split("e")
    return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"


def check_fits(what: str, count: float, unit: str, bytes_per_unit: float, hint: str) -> float:
    """Return the estimate ``count * bytes_per_unit`` (bytes); raise InputError if it exceeds what is available.

    ``what`` names the request ("lidar 'vlp-16': a scan"), ``unit`` the counted things ("rays"), ``hint``
    what to change ("raise horizontal_resolution_deg"). The message reads: ``lidar 'x': a scan needs
    about 27 GiB (3.6e9 rays), more than the 18 GiB this machine has available; raise ...``.
    """
    need = float(count) * float(bytes_per_unit)
    have = available_bytes()
    if have is not None and need > have:
        raise InputError(
            f"{what} needs about {format_bytes(need)} ({_format_count(float(count))} {unit}), more than the "
            f"{format_bytes(have)} this machine has available; {hint}"
        )
    return need
