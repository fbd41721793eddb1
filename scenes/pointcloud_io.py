"""Point clouds: the :class:`PointCloud` a LIDAR scan returns, and its files (PLY, KITTI .bin, LAS 1.4).

- PLY, binary little endian, one ``vertex`` element with the named properties ``x y z`` (double),
  ``intensity`` (float), ``ring`` (int), ``t`` (double, s from scan start), ``return_number`` and
  ``num_returns`` (uchar), ``instance_id`` and ``class_id`` (int). Only uchar, int, float and double
  are used because Open3D's PLY reader skips the other PLY types (char, short, ushort, uint). Header comments record the frame,
  the scan start time and the class names (``comment class_names ["ground", "tree"]``, JSON).
  Readable by Open3D (``o3d.t.io.read_point_cloud``), trimesh and plyfile.
- KITTI ``.bin``: float32 rows ``x, y, z, intensity`` (the KITTI Velodyne format, Geiger et al.,
  "Vision meets robotics: the KITTI dataset", IJRR 32(11), 2013).
- LAS 1.4 point format 6 through laspy: intensity scaled to 0..65535, return number, number of
  returns, ASPRS classification from the semantic class, GPS time = scan start time + ``t``, and extra
  bytes ``ring``, ``instance_id``, ``class_id``. The header's file creation date is fixed
  (:data:`LAS_CREATION_DATE`, 2000-01-01) rather than today's, so the same seed gives the same bytes
  on any day.

Every writer goes through :func:`uasim.fileio.atomic_path`, so a failed write leaves no file.
"""

from __future__ import annotations

import datetime
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uasim._version import __version__
from uasim.config import check_choice
from uasim.errors import InputError
from uasim.fileio import atomic_path

__all__ = [
    "ASPRS_CLASSES",
    "FORMATS",
    "LAS_CREATION_DATE",
    "PLY_DTYPE",
    "PointCloud",
    "asprs_class",
    "read_ply",
    "write_kitti_bin",
    "write_las",
    "write_ply",
    "write_point_cloud",
]

# The LAS header's "file creation day/year": fixed, so that the bytes depend on the scan only.
LAS_CREATION_DATE = datetime.date(2000, 1, 1)

# format name -> file extension
FORMATS: dict[str, str] = {"ply": ".ply", "kitti": ".bin", "las": ".las"}

PLY_DTYPE = np.dtype(
    [
        ("x", "<f8"),
        ("y", "<f8"),
        ("z", "<f8"),
        ("intensity", "<f4"),
        ("ring", "<i4"),
        ("t", "<f8"),
        ("return_number", "u1"),
        ("num_returns", "u1"),
        ("instance_id", "<i4"),
        ("class_id", "<i4"),
    ]
)
_PLY_TYPES = {"<f8": "double", "<f4": "float", "<u2": "ushort", "|u1": "uchar", "<i4": "int"}
_PLY_NUMPY = {"double": "<f8", "float64": "<f8", "float": "<f4", "float32": "<f4", "ushort": "<u2",
              "uint16": "<u2", "uchar": "u1", "uint8": "u1", "int": "<i4", "int32": "<i4",
              "short": "<i2", "int16": "<i2", "uint": "<u4", "uint32": "<u4", "char": "i1", "int8": "i1"}

# ASPRS standard point classes, LAS 1.4 R15 (ASPRS 2019), Table 17. Semantic class names map here
# case-insensitively; anything else (and LIDAR points with no class) is 1, "unclassified".
ASPRS_CLASSES: dict[str, int] = {
    "ground": 2,
    "terrain": 2,
    "low_vegetation": 3,
    "medium_vegetation": 4,
    "tree": 5,
    "trunk": 5,
    "bark": 5,
    "crown": 5,
    "foliage": 5,
    "leaves": 5,
    "vegetation": 5,
    "high_vegetation": 5,
    "building": 6,
    "water": 9,
}
_UNCLASSIFIED = 1


def asprs_class(class_name: str) -> int:
    """The ASPRS LAS classification code of a semantic class name (1 "unclassified" if unknown)."""
    return ASPRS_CLASSES.get(str(class_name).lower(), _UNCLASSIFIED)


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Columns of one LIDAR scan, N points.

    xyz: (N, 3) float64 metres, in ``frame`` ("world": ENU world; "sensor": the LIDAR's FLU frame at
    each point's firing time). intensity: (N,) float32, 0..1 (see :mod:`uasim.scenes.lidar`). ring: (N,)
    uint16 channel index. t_s: (N,) float64 seconds from the scan start ``t0_s``. return_number:
    (N,) uint8, 1 = nearest echo of its pulse; num_returns: (N,) uint8, echoes the pulse produced.
    instance_id: (N,) int64 object id; class_id: (N,) int32 index into ``class_names``.
    range_m: (N,) float32 measured range from the sensor, metres.
    """

    xyz: np.ndarray
    intensity: np.ndarray
    ring: np.ndarray
    t_s: np.ndarray
    return_number: np.ndarray
    num_returns: np.ndarray
    instance_id: np.ndarray
    class_id: np.ndarray
    class_names: tuple[str, ...] = ()
    frame: str = "world"
    t0_s: float = 0.0
    range_m: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        check_choice("frame", self.frame, ("world", "sensor"))
        n = len(self.xyz)
        cast = {
            "xyz": np.float64, "intensity": np.float32, "ring": np.uint16, "t_s": np.float64,
            "return_number": np.uint8, "num_returns": np.uint8, "instance_id": np.int64,
            "class_id": np.int32, "range_m": np.float32,
        }
        for name, dtype in cast.items():
            value = getattr(self, name)
            if value is None and name == "range_m":
                value = np.full(n, np.nan, np.float32)
            value = np.asarray(value, dtype)
            if len(value) != n:
                raise InputError(f"PointCloud column {name} has {len(value)} rows, xyz has {n}")
            object.__setattr__(self, name, value)
        if self.xyz.shape != (n, 3):
            raise InputError(f"PointCloud xyz must have shape (N, 3), got {self.xyz.shape}")
        object.__setattr__(self, "class_names", tuple(str(c) for c in self.class_names))
        object.__setattr__(self, "t0_s", float(self.t0_s))

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def x(self) -> np.ndarray:
        return self.xyz[:, 0]

    @property
    def y(self) -> np.ndarray:
        return self.xyz[:, 1]

    @property
    def z(self) -> np.ndarray:
        return self.xyz[:, 2]

    @property
    def class_name(self) -> np.ndarray:
        """(N,) semantic class names of the points (``""`` for an id outside ``class_names``)."""
        names = np.asarray(list(self.class_names) + [""], dtype=object)
        ids = np.where((self.class_id >= 0) & (self.class_id < len(self.class_names)), self.class_id, -1)
        return names[ids]

    def to_records(self) -> np.ndarray:
        """The points as a structured array with the PLY field names (:data:`PLY_DTYPE`)."""
        rec = np.empty(len(self), PLY_DTYPE)
        rec["x"], rec["y"], rec["z"] = self.xyz.T
        rec["intensity"] = self.intensity
        rec["ring"] = self.ring
        rec["t"] = self.t_s
        rec["return_number"] = self.return_number
        rec["num_returns"] = self.num_returns
        info = np.iinfo(np.int32)
        if len(self) and (self.instance_id.min() < info.min or self.instance_id.max() > info.max):
            raise InputError("instance ids outside the int32 range cannot be written to PLY")
        rec["instance_id"] = self.instance_id
        rec["class_id"] = self.class_id
        return rec


def _ply_header(cloud: PointCloud) -> bytes:
    names = json.dumps(list(cloud.class_names)).replace("\n", " ")
    lines = [
        "ply",
        "format binary_little_endian 1.0",
        "comment generated by uasim",
        f"comment frame {cloud.frame}",
        f"comment t0_s {cloud.t0_s!r}",
        f"comment class_names {names}",
        f"element vertex {len(cloud)}",
    ]
    for name in PLY_DTYPE.names:
        lines.append(f"property {_PLY_TYPES[PLY_DTYPE[name].str]} {name}")
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii", errors="replace")


def write_ply(path: str | os.PathLike, cloud: PointCloud) -> Path:
    """Write ``cloud`` as a binary little-endian PLY (fields as in :data:`PLY_DTYPE`); return the path."""
    records = cloud.to_records()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(_ply_header(cloud))
            records.tofile(fh)
    return Path(path)


def read_ply(path: str | os.PathLike) -> PointCloud:
    """Read a PLY written by :func:`write_ply` (binary little endian, the same vertex properties)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise InputError(f"cannot read point cloud {str(path)!r}: {exc.strerror}") from None
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise InputError(f"{str(path)!r} is not a PLY file")
    header = raw[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise InputError(f"{str(path)!r}: only binary little-endian PLY is read")
    meta: dict[str, str] = {}
    count, fields = None, []
    for line in header:
        parts = line.split()
        if parts[:1] == ["comment"] and len(parts) >= 2:
            meta[parts[1]] = line.split(None, 2)[2] if len(parts) > 2 else ""
        elif parts[:2] == ["element", "vertex"]:
            count = int(parts[2])
        elif parts[:1] == ["property"] and count is not None:
            if parts[1] not in _PLY_NUMPY:
                raise InputError(f"{str(path)!r}: unsupported PLY property type {parts[1]!r}")
            fields.append((parts[2], _PLY_NUMPY[parts[1]]))
    if count is None:
        raise InputError(f"{str(path)!r} has no vertex element")
    dtype = np.dtype(fields)
    body = raw[end + len(b"end_header\n"):]
    if len(body) < count * dtype.itemsize:
        raise InputError(f"{str(path)!r} is truncated: {count} points need {count * dtype.itemsize} bytes")
    rec = np.frombuffer(body, dtype, count=count)
    names = dtype.names
    missing = [n for n in PLY_DTYPE.names if n not in names]
    if missing:
        raise InputError(f"{str(path)!r} lacks the PLY properties {', '.join(missing)}")
    return PointCloud(
        xyz=np.stack([rec["x"], rec["y"], rec["z"]], axis=1),
        intensity=rec["intensity"],
        ring=rec["ring"],
        t_s=rec["t"],
        return_number=rec["return_number"],
        num_returns=rec["num_returns"],
        instance_id=rec["instance_id"],
        class_id=rec["class_id"],
        class_names=tuple(json.loads(meta.get("class_names", "[]"))),
        frame=meta.get("frame", "world"),
        t0_s=float(meta.get("t0_s", 0.0)),
    )


def write_kitti_bin(path: str | os.PathLike, cloud: PointCloud) -> Path:
    """Write ``cloud`` as KITTI Velodyne ``.bin``: float32 rows (x, y, z, intensity); return the path."""
    rows = np.empty((len(cloud), 4), "<f4")
    rows[:, :3] = cloud.xyz
    rows[:, 3] = cloud.intensity
    with atomic_path(path) as tmp:
        rows.tofile(tmp)
    return Path(path)


def write_las(path: str | os.PathLike, cloud: PointCloud) -> Path:
    """Write ``cloud`` as LAS 1.4, point format 6 (0.1 mm coordinate scale); return the path.

    intensity -> round(intensity * 65535) clipped to 0..65535; classification per
    :data:`ASPRS_CLASSES`; gps_time = ``cloud.t0_s + t_s``; extra bytes ring, instance_id, class_id.
    The header's creation date is :data:`LAS_CREATION_DATE` and its generating software
    ``uasim <version>``, so the same scan gives the same bytes on any day.
    """
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.creation_date = LAS_CREATION_DATE
    header.generating_software = f"uasim {__version__}"
    header.add_extra_dims(
        [
            laspy.ExtraBytesParams(name="ring", type=np.uint16, description="LIDAR channel"),
            laspy.ExtraBytesParams(name="instance_id", type=np.int64, description="object id"),
            laspy.ExtraBytesParams(name="class_id", type=np.int32, description="uasim class index"),
        ]
    )
    scale_m = 1e-4
    header.scales = np.full(3, scale_m)
    header.offsets = np.floor(cloud.xyz.min(axis=0)) if len(cloud) else np.zeros(3)
    extent = (cloud.xyz.max(axis=0) - header.offsets) if len(cloud) else np.zeros(3)
    if np.any(extent / scale_m > np.iinfo(np.int32).max):
        raise InputError(f"point cloud spans more than {np.iinfo(np.int32).max * scale_m:.0f} m; LAS cannot hold it")
    las = laspy.LasData(header)
    las.x, las.y, las.z = cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]
    las.intensity = np.round(np.clip(cloud.intensity.astype(np.float64), 0.0, 1.0) * 65535).astype(np.uint16)
    # Point format 6 holds return numbers 1..15 (4 bits).
    las.return_number = np.clip(cloud.return_number, 1, 15).astype(np.uint8)
    las.number_of_returns = np.clip(cloud.num_returns, 1, 15).astype(np.uint8)
    codes = np.array([asprs_class(c) for c in cloud.class_names] + [_UNCLASSIFIED], np.uint8)
    ids = np.where((cloud.class_id >= 0) & (cloud.class_id < len(cloud.class_names)), cloud.class_id, -1)
    las.classification = codes[ids]
    las.gps_time = cloud.t0_s + cloud.t_s
    las.ring = cloud.ring
    las.instance_id = cloud.instance_id
    las.class_id = cloud.class_id
    with atomic_path(path) as tmp:
        las.write(str(tmp))
    return Path(path)


_WRITERS = {"ply": write_ply, "kitti": write_kitti_bin, "las": write_las}


def write_point_cloud(path: str | os.PathLike, cloud: PointCloud, format: str | None = None) -> Path:
    """Write ``cloud`` in ``format`` ("ply", "kitti", "las"; default: from the extension)."""
    if format is None:
        suffix = Path(path).suffix.lower()
        by_ext = {ext: name for name, ext in FORMATS.items()}
        if suffix not in by_ext:
            raise InputError(f"unknown point-cloud extension {suffix!r}; choose one of: {', '.join(by_ext)}")
        format = by_ext[suffix]
    check_choice("point-cloud format", format, list(FORMATS))
    return _WRITERS[format](path, cloud)
