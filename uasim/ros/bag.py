"""Writing ROS 2 bags: one MCAP file (in a rosbag2 folder, or bare), atomic, with sim-time stamps.

The container is written by :mod:`rosbags` (``rosbags.rosbag2.Writer`` at rosbag2 format version 9 with
its MCAP storage plugin, message types from its ROS 2 Jazzy typestore): the ``ros2msg`` schemas with
their full dependent definitions, per channel the ``offered_qos_profiles`` that ``ros2 bag play`` reads
(without them ``/tf_static`` would not latch on replay), and ``metadata.yaml``. Chunks are zstd
compressed (the MCAP storage's own compression, which Foxglove, ``ros2 bag`` and every MCAP reader
open). The one addition here is MCAP metadata records (rosbags writes only its ``rosbag2`` record):
:class:`BagWriter` ``add_metadata(name, {key: value})`` puts the run's config and summary there.

Time: every stamp is :data:`EPOCH_NS` plus the simulation time, the same in header stamps and in the
log times, so a bag is a pure function of the run and the same seed gives the same bytes.

Output: :func:`bag_output` writes to a temporary sibling and renames it into place at the end. A
truncated MCAP cannot be read, so an interrupted run leaves no bag (and a folder or file that was
there stays as it was). ``OUT`` ending in ``.mcap`` is one bare MCAP file (``ros2 bag`` opens those);
any other ``OUT`` is a rosbag2 folder holding ``metadata.yaml``, ``OUT.mcap`` and uasim's manifest.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import struct
from collections.abc import Iterator, Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from uasim.errors import InputError

__all__ = ["EPOCH_NS", "BagWriter", "bag_output", "check_bag_path", "is_mcap_path", "stamp_ns", "typestore"]

# 2025-01-01T00:00:00Z: simulation time 0 of every recording (ns since the Unix epoch).
EPOCH_NS = 1_735_689_600 * 1_000_000_000
_DISTRO = "ROS2_JAZZY"


def stamp_ns(t_s) -> np.ndarray | int:
    """The stamp (ns since the Unix epoch) of simulation time ``t_s`` (s, scalar or array)."""
    ns = EPOCH_NS + np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    return int(ns) if np.ndim(ns) == 0 else ns


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy typestore of rosbags (message classes, CDR serialisation, definitions)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(getattr(Stores, _DISTRO))


def is_mcap_path(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a bare MCAP file (it ends in ``.mcap``) rather than a rosbag2 folder."""
    return Path(path).suffix.lower() == ".mcap"


def check_bag_path(path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Check, before any work, that a bag can be written at ``path``; return it as a Path.

    A ``.mcap`` path: its folder must exist and be writable, and it must not be a folder. Any other
    path is a rosbag2 folder: a new name, an empty folder, a bag folder uasim wrote (replaced whole) or,
    with ``overwrite``, any folder (:func:`uasim.fileio.check_output_dir`). InputError otherwise.
    """
    from uasim.fileio import check_output_dir, check_parent_writable

    path = Path(path)
    try:
        if is_mcap_path(path):
            if path.is_dir():
                raise InputError(f"{str(path)!r} is a folder; give a new .mcap file name or a rosbag2 folder name")
            return check_parent_writable(path)
        return check_output_dir(path, overwrite=overwrite)
    except InputError as exc:
        raise InputError(f"bag: {exc} (a bag is a rosbag2 folder, or a file ending in .mcap)") from None


@contextlib.contextmanager
def bag_output(path: str | os.PathLike, *, overwrite: bool = False,
               manifest: Mapping[str, Any] | None = None) -> Iterator[Path]:
    """Yield the (not yet existing) folder for ``rosbags.rosbag2.Writer``; on success the bag becomes ``path``.

    A rosbag2 folder is built inside :func:`uasim.fileio.atomic_dir` (with ``manifest``); a bare
    ``.mcap`` is written in a temporary folder beside ``path`` and renamed onto it
    (:func:`uasim.fileio.atomic_path`). On any exception nothing is left behind.
    """
    from uasim.fileio import atomic_dir, atomic_path

    path = check_bag_path(path, overwrite=overwrite)
    name = path.stem if is_mcap_path(path) else path.name
    if is_mcap_path(path):
        with atomic_path(path) as tmp_file:
            # .<name>.uasim-tmp.<pid>.<random>.d: a dead process's leftover that the next write removes
            work = tmp_file.with_suffix(".d")
            work.mkdir()
            try:
                yield work / name
                os.replace(work / name / f"{name}.mcap", tmp_file)
            finally:
                shutil.rmtree(work, ignore_errors=True)
        return
    with atomic_dir(path, overwrite=overwrite, manifest=manifest) as tmp:
        yield tmp / name
        for entry in (tmp / name).iterdir():  # the bag's files, named after the final folder
            os.replace(entry, tmp / entry.name)
        (tmp / name).rmdir()


def _qos(latched: bool):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    unset = QosTime(0, 0)  # RMW_DURATION_UNSPECIFIED: infinite deadline, lifespan and lease
    return Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE, unset, unset,
               QosLiveliness.AUTOMATIC, unset, False)


def _storage_class():
    """rosbags' MCAP storage writer, plus MCAP metadata records (indexed in the summary)."""
    from io import BytesIO

    from rosbags.rosbag2 import storage_mcap as sm

    message_head = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time

    def record(fields: list[tuple[str, object]]) -> BytesIO:
        rec = BytesIO()
        for kind, value in fields:
            {"str": sm.write_string, "u64": sm.write_uint64, "u32": sm.write_uint32}[kind](rec, value)
        return rec

    class Storage(sm.McapWriter):
        metadata_records: list[tuple[str, dict[str, str]]] = []

        def write(self, connection, timestamp: int, data) -> None:
            # rosbags' Message record, packed at once (a flight writes thousands).
            chunk, cid = self.chunk, connection.id
            self.message_start_time = min(timestamp, self.message_start_time)
            self.message_end_time = max(timestamp, self.message_end_time)
            self.channel_stats[cid] += 1
            chunk.message_start_time = min(timestamp, chunk.message_start_time)
            chunk.message_end_time = max(timestamp, chunk.message_end_time)
            chunk.msgs[cid].append((timestamp, chunk.bio.tell()))
            chunk.bio.write(message_head.pack(0x05, 22 + len(data), cid, 0, timestamp, timestamp))
            chunk.bio.write(data)
            if chunk.bio.tell() > 2**20:
                self.close_chunk()

        def close(self, version: int, metadata: str) -> None:
            if self.chunk.bio.tell():
                self.close_chunk()
            index = []
            for name, data in self.metadata_records:  # after the last chunk, before rosbags' own record
                pairs = record([f for k, v in data.items() for f in (("str", k), ("str", v))]).getvalue()
                rec = record([("str", name), ("u32", len(pairs))])
                rec.write(pairs)
                start = self.bio.tell()
                sm.write_record(self.bio, 0x0C, rec)
                index.append((start, self.bio.tell() - start, name))
            original = sm.write_record

            def write_record(bio, opcode, rec):
                # rosbags' summary knows one metadata record: index ours beside it, count them all.
                if bio is self.bio and opcode == 0x0D:
                    for start, length, name in index:
                        original(bio, 0x0D, record([("u64", start), ("u64", length), ("str", name)]))
                elif bio is self.bio and opcode == 0x0B:
                    data = bytearray(rec.getvalue())
                    at = 8 + 2 + 4 + 4  # message, schema, channel and attachment counts come first
                    data[at:at + 4] = (int.from_bytes(data[at:at + 4], "little") + len(index)).to_bytes(4, "little")
                    rec = BytesIO(bytes(data))
                    rec.seek(0, 2)
                original(bio, opcode, rec)

            sm.write_record = write_record
            try:
                super().close(version, metadata)
            finally:
                sm.write_record = original

    return Storage


class BagWriter:
    """A rosbag2 (version 9, MCAP) writer with topics by name, sim-time stamps and MCAP metadata.

    ``topic(name, msgtype, latched=False)`` registers a channel (latched: transient-local durability,
    depth 1, what ``/tf_static`` and a map need); ``write(name, t_ns, message)`` serialises a rosbags
    message object; ``write_cdr(name, t_ns, data)`` takes CDR bytes made elsewhere;
    ``add_metadata(name, mapping)`` adds an MCAP metadata record. Use it as a context manager on a
    path from :func:`bag_output`.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        from rosbags.rosbag2 import Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

        storage = _storage_class()

        class _Writer(Writer):
            STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: storage}

        self._writer = _Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._connections: dict[str, Any] = {}
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self.types = typestore().types

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self._writer.storage.metadata_records = list(self._metadata)
        return self._writer.__exit__(exc_type, exc, tb)

    def topic(self, name: str, msgtype: str, *, latched: bool = False) -> None:
        if name in self._connections:
            return
        self._connections[name] = self._writer.add_connection(
            name, msgtype, typestore=typestore(), offered_qos_profiles=[_qos(latched)])

    def write(self, name: str, t_ns: int, message: Any) -> None:
        self.write_cdr(name, t_ns, typestore().serialize_cdr(message, self._connections[name].msgtype))

    def write_cdr(self, name: str, t_ns: int, data: bytes | memoryview) -> None:
        # rosbags' Writer.write without its per-message checks (the connection is ours, no message compression)
        writer, conn, t_ns = self._writer, self._connections[name], int(t_ns)
        writer.storage.write(conn, t_ns, data)
        writer.counts[conn.id] += 1
        writer.min_timestamp = min(t_ns, writer.min_timestamp)
        writer.max_timestamp = max(t_ns, writer.max_timestamp)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record ``name`` holding string ``data`` (written when the bag closes)."""
        self._metadata.append((str(name), {str(k): str(v) for k, v in data.items()}))
