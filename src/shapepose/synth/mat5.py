"""MATLAB v5 encoding of the values SynthPascal writes, byte for byte what ``scipy.io.savemat``
writes for them (``format="5"``, no compression, ``oned_as="row"``).

Why not savemat itself: it walks every element in Python through several layers (writing took
27% of synthesis in ``benchmarks/bench_synthesize.py``), while the
annotations need five kinds of value only. This encoder writes those kinds, and refuses any other
with a TypeError instead of guessing: dicts (1x1 structs, fields in insertion order), structured
object arrays (struct arrays), other object arrays (cells), ``str`` (char rows), Python and NumPy
floats (1x1 doubles) and float64 arrays. ``tests/test_synth.py`` checks the bytes against
savemat's for every annotation and CAD file of a generation; reading stays with ``scipy.io.loadmat``.
"""

from __future__ import annotations

import struct

import numpy as np

MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX, MI_UTF8 = 1, 5, 6, 9, 14, 16
MX_CELL, MX_STRUCT, MX_CHAR, MX_DOUBLE = 1, 2, 4, 6
MAX_FIELD_NAME = 31   # savemat without long_field_names
HEADER_TEXT_BYTES = 116


def _element(mdtype: int, data: bytes) -> bytes:
    """A data element: tag and data, the data packed into the tag when it has at most 4 bytes,
    else padded to 8 bytes."""
    if len(data) <= 4:
        return struct.pack("<I", (len(data) << 16) + mdtype) + data.ljust(4, b"\0")
    return struct.pack("<II", mdtype, len(data)) + data + b"\0" * (-len(data) % 8)


def _matrix(mclass: int, dims: tuple[int, ...], body: bytes, name: bytes = b"") -> bytes:
    """A miMATRIX element: array flags, dimensions, name, then ``body``."""
    inner = (struct.pack("<IIII", MI_UINT32, 8, mclass, 0)
             + _element(MI_INT32, struct.pack(f"<{len(dims)}i", *dims))
             + _element(MI_INT8, name) + body)
    return struct.pack("<II", MI_MATRIX, len(inner)) + inner


def _dims(arr: np.ndarray) -> tuple[int, ...]:
    """MATLAB's dimensions of ``arr`` (scipy's ``matdims`` with ``oned_as="row"``)."""
    if arr.ndim == 0:
        return (1, 1)
    if arr.ndim == 1:
        return (1, arr.shape[0]) if arr.shape[0] else (0, 0)
    return arr.shape


def _struct(fields: list[str], rows: list[list[object]], dims: tuple[int, ...], name: bytes) -> bytes:
    """A struct array of ``fields``; ``rows`` holds each element's field values, column-major."""
    length = max(len(f) for f in fields) + 1
    if length > MAX_FIELD_NAME + 1:
        raise ValueError(f"Field names are restricted to {MAX_FIELD_NAME} characters")
    body = [_element(MI_INT32, struct.pack("<i", length)),
            _element(MI_INT8, b"".join(f.encode("ascii").ljust(length, b"\0") for f in fields))]
    body.extend(_value(item) for row in rows for item in row)
    return _matrix(MX_STRUCT, dims, b"".join(body), name)


def _value(value: object, name: bytes = b"") -> bytes:
    """One value as a miMATRIX element (see the module docstring for the kinds)."""
    if isinstance(value, dict):
        if not value:
            raise TypeError("an empty dict (empty struct) is not a SynthPascal value")
        return _struct(list(value), [list(value.values())], (1, 1), name)
    if isinstance(value, str):
        if not value:
            return _matrix(MX_CHAR, (0, 0), _element(MI_UTF8, b""), name)
        return _matrix(MX_CHAR, (1, len(value)), _element(MI_UTF8, value.encode("ascii")), name)
    if isinstance(value, float):
        return _matrix(MX_DOUBLE, (1, 1), _element(MI_DOUBLE, struct.pack("<d", value)), name)
    if isinstance(value, np.ndarray):
        if value.dtype.names:
            fields = list(value.dtype.names)
            items = np.atleast_2d(value).flatten("F")
            return _struct(fields, [[item[f] for f in fields] for item in items], _dims(value), name)
        if value.dtype == object:
            cells = b"".join(_value(item) for item in np.atleast_2d(value).flatten("F"))
            return _matrix(MX_CELL, _dims(value), cells, name)
        if value.dtype == np.float64:
            return _matrix(MX_DOUBLE, _dims(value), _element(MI_DOUBLE, value.tobytes(order="F")), name)
    raise TypeError(f"cannot encode {type(value).__name__} "
                    f"{getattr(value, 'dtype', '')} as a SynthPascal MATLAB value")


def encode(variables: dict[str, object], header_text: bytes) -> bytes:
    """A whole MATLAB v5 file: the 128-byte header (``header_text`` padded with spaces where
    savemat writes its creation time), then each variable."""
    if len(header_text) > HEADER_TEXT_BYTES:
        raise ValueError(f"MAT header text is {len(header_text)} bytes, at most {HEADER_TEXT_BYTES}")
    header = header_text.ljust(HEADER_TEXT_BYTES, b" ") + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM"
    return header + b"".join(_value(value, name.encode("latin1")) for name, value in variables.items())
