"""CDR (ROS 2's little-endian wire format) for many messages of one fixed layout at once.

A topic at the trajectory's rate carries hundreds of messages that differ only in their numbers: the
same frame ids, no variable-length data. :class:`CdrBatch` lays such a message out once (each field at
its CDR alignment, counted from the end of the 4-byte encapsulation header) and writes the fields of
all N messages as numpy columns, so the per-message cost is a slice, not a Python object and a
serialiser call. The field order is the message definition's; the tests compare every batched type
with rosbags' own serialisation, byte for byte.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CdrBatch", "sequence_cdr"]

_HEADER = np.array([0, 1, 0, 0], np.uint8)  # CDR, little endian


class CdrBatch:
    """``n`` messages built field by field in definition order; :meth:`messages` gives their bytes.

    ``scalar(dtype, values)``: one number per message (``values`` (n,) or a constant);
    ``array(dtype, values)``: a fixed-length array, ``values`` (n, k) or (k,); ``string(text)``: the
    same string in every message; ``empty_sequence()``: a sequence of length 0.
    """

    def __init__(self, n: int, *, origin: int = 0) -> None:
        self.n = int(n)
        self._origin = int(origin)  # where the first field lies in the payload (for nested sequences)
        self._pos = 0
        self._parts: list[tuple[int, np.ndarray]] = []  # (offset in the payload, (n, size) uint8 columns)

    def _align(self, size: int) -> None:
        self._pos += (-(self._origin + self._pos)) % size

    def offset(self, size: int) -> int:
        """Where (in the payload, after the 4-byte header) the next field of ``size`` bytes will start."""
        self._align(size)
        return self._pos

    def _put(self, dtype, values, count: int) -> None:
        dtype = np.dtype(dtype).newbyteorder("<")
        self._align(dtype.itemsize)
        shape = (self.n,) if count == 1 else (self.n, count)
        cols = np.ascontiguousarray(np.broadcast_to(np.asarray(values).astype(dtype), shape))
        self._parts.append((self._pos, cols.view(np.uint8).reshape(self.n, -1)))
        self._pos += dtype.itemsize * count

    def scalar(self, dtype, values) -> CdrBatch:
        self._put(dtype, values, 1)
        return self

    def array(self, dtype, values) -> CdrBatch:
        values = np.asarray(values)
        self._put(dtype, values, int(values.shape[-1]))
        return self

    def string(self, text: str) -> CdrBatch:
        data = text.encode() + b"\0"
        self.scalar(np.uint32, len(data))
        self._parts.append((self._pos, np.broadcast_to(np.frombuffer(data, np.uint8), (self.n, len(data)))))
        self._pos += len(data)
        return self

    def strings(self, texts: np.ndarray) -> CdrBatch:
        """A different string in each message, all of one length: ``texts`` (n,) of numpy bytes (``S<k>``)."""
        texts = np.asarray(texts, dtype=np.bytes_)
        width = texts.dtype.itemsize
        self.scalar(np.uint32, width + 1)
        cols = np.zeros((self.n, width + 1), np.uint8)
        cols[:, :width] = np.frombuffer(texts.tobytes(), np.uint8).reshape(self.n, width)
        self._parts.append((self._pos, cols))
        self._pos += width + 1
        return self

    def empty_sequence(self) -> CdrBatch:
        return self.scalar(np.uint32, 0)

    def stamp(self, t_ns: np.ndarray, frame_id: str) -> CdrBatch:
        """A std_msgs/Header: builtin_interfaces/Time from ``t_ns`` (ns since the epoch) and ``frame_id``."""
        t_ns = np.asarray(t_ns, np.int64)
        return self.scalar(np.int32, t_ns // 1_000_000_000).scalar(np.uint32, t_ns % 1_000_000_000).string(frame_id)

    def rows(self) -> np.ndarray:
        """(n, size) uint8: each message's fields, without the encapsulation header (an element of a
        sequence that starts at ``origin`` in its message's payload)."""
        out = np.zeros((self.n, self._pos), np.uint8)
        for offset, cols in self._parts:
            out[:, offset: offset + cols.shape[1]] = cols
        return out

    def messages(self) -> list[bytes]:
        """The ``n`` serialised messages (encapsulation header included)."""
        head = _HEADER.tobytes()
        return [head + row.tobytes() for row in self.rows()]


def sequence_cdr(layouts, head: bytes = b"") -> bytes:
    """A message whose fields are ``head`` (CDR bytes of the fields before, from the payload's start)
    and then one sequence of structs (a MarkerArray, a Path's poses): the count, then each element at
    its 4-byte alignment. ``layouts[origin]`` holds the elements' bytes (uint8 rows) laid out as if
    each began at ``origin``, for origin 0 and 4 (modulo 8: the two layouts 8-byte fields allow)."""
    n = len(layouts[0])
    out = bytearray(_HEADER.tobytes()) + head
    out += bytes((-(len(out) - 4)) % 4)
    out += np.uint32(n).tobytes()
    for k in range(n):
        out += bytes((-(len(out) - 4)) % 4)
        out += layouts[(len(out) - 4) % 8][k].tobytes()
    return bytes(out)
