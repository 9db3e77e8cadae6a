"""A writer of PX4's ULog format (version 1), for Flight Review and PlotJuggler.

pyulog reads ULog but cannot write it, so this writes the documented binary format
(docs.px4.io, "ULog File Format"): a 16-byte header, the flag bits, then the definitions
(formats 'F', info 'I', parameters 'P') and the data (subscriptions 'A', data 'D', logged
strings 'L', parameter changes 'P'). Every message is a uint16 payload size, a uint8 type and
the payload, little endian. Pure: it writes to a binary file object it is given.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import BinaryIO

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
# ULog type -> struct code
TYPES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
         "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}


class ULogError(ValueError):
    """A format or a message the writer cannot write (or the format forbids)."""


def _struct_of(fields: Sequence[tuple[str, str]]) -> struct.Struct:
    code = "<"
    for ftype, _ in fields:
        base, _, n = ftype.partition("[")
        if base not in TYPES:
            raise ULogError(f"unknown ULog type {ftype!r}")
        code += (n.rstrip("]") if n else "") + TYPES[base]
    return struct.Struct(code)


class ULogWriter:
    """Definitions first (:meth:`format`, :meth:`info`, :meth:`param`), then :meth:`begin_data`
    and the data (:meth:`subscribe`, :meth:`data`, :meth:`log`, :meth:`param`)."""

    def __init__(self, fh: BinaryIO, start_us: int) -> None:
        self.fh = fh
        self.fh.write(MAGIC + bytes([VERSION]) + struct.pack("<Q", start_us))
        self._msg(b"B", bytes(16) + bytes(24))  # no compat or incompat flags, no appended data
        self._formats: dict[str, struct.Struct] = {}
        self._subs: dict[int, struct.Struct] = {}
        self._in_data = False

    def _msg(self, kind: bytes, payload: bytes) -> None:
        if len(payload) > 0xFFFF:
            raise ULogError(f"a {kind.decode()} message of {len(payload)} bytes (at most 65535)")
        self.fh.write(struct.pack("<HB", len(payload), kind[0]) + payload)

    def format(self, name: str, fields: Sequence[tuple[str, str]]) -> None:
        """A message format: fields (type, name), the first ``uint64_t timestamp`` [us]."""
        if self._in_data:
            raise ULogError("formats belong to the definitions section")
        if not fields or fields[0] != ("uint64_t", "timestamp"):
            raise ULogError(f"{name}: the first field is uint64_t timestamp")
        self._formats[name] = _struct_of(fields)
        self._msg(b"F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode())

    def _keyed(self, kind: bytes, key_type: str, key: str, value: bytes) -> None:
        k = f"{key_type} {key}".encode()
        self._msg(kind, bytes([len(k)]) + k + value)

    def info(self, key: str, value: str | int) -> None:
        """An information field: a string (``char[n]``) or an int32."""
        if isinstance(value, str):
            b = value.encode()
            self._keyed(b"I", f"char[{len(b)}]", key, b)
        else:
            self._keyed(b"I", "int32_t", key, struct.pack("<i", int(value)))

    def param(self, name: str, value: float, integer: bool = False) -> None:
        """A parameter: in the definitions its initial value, in the data a change."""
        if integer:
            self._keyed(b"P", "int32_t", name, struct.pack("<i", int(value)))
        else:
            self._keyed(b"P", "float", name, struct.pack("<f", float(value)))

    def begin_data(self) -> None:
        self._in_data = True

    def subscribe(self, msg_id: int, name: str, multi_id: int = 0) -> None:
        """An 'A' message: data of format ``name`` will come with ``msg_id``."""
        if not self._in_data:
            raise ULogError("subscriptions belong to the data section (begin_data first)")
        if name not in self._formats:
            raise ULogError(f"no format {name!r}")
        self._subs[msg_id] = self._formats[name]
        self._msg(b"A", struct.pack("<BH", multi_id, msg_id) + name.encode())

    def data(self, msg_id: int, *values) -> None:
        """One sample of subscription msg_id, its fields' values in order (arrays flattened)."""
        try:
            self._msg(b"D", struct.pack("<H", msg_id) + self._subs[msg_id].pack(*values))
        except KeyError:
            raise ULogError(f"no subscription {msg_id}") from None
        except struct.error as exc:
            raise ULogError(f"subscription {msg_id}: {exc}") from None

    def log(self, level: int, t_us: int, text: str) -> None:
        """A logged string; level as MAV_SEVERITY (0 emergency .. 7 debug)."""
        self._msg(b"L", struct.pack("<BQ", ord("0") + max(0, min(7, int(level))), t_us) + text.encode())
