"""Exact CDR (XCDR1, as rmw_fastrtps) size and alignment gaps of a rosidl message, to trim rclpy's
``serialize_message`` output to the bytes a DDS subscriber receives, with zero padding."""

from __future__ import annotations

from typing import Any

_BASIC_SIZES = {
    "boolean": 1,
    "octet": 1,
    "char": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "int64": 8,
    "uint64": 8,
    "double": 8,
}


class _Unsupported(Exception):
    pass


def _str_len(s: Any) -> int:
    return len(s) if isinstance(s, str) and s.isascii() else len(str(s).encode("utf-8"))


def _pad(off: int, n: int, gaps: list[tuple[int, int]]) -> int:
    p = -off % n
    if p:
        gaps.append((off, p))
    return off + p


def _size_of(t: Any, value: Any, off: int, gaps: list[tuple[int, int]]) -> int:
    """Offset after ``value`` of rosidl type ``t`` serialized (XCDR1, as rmw_fastrtps) from ``off``;
    alignment gaps are appended to ``gaps``."""
    from rosidl_parser import definition as d

    if isinstance(t, d.BasicType):
        n = _BASIC_SIZES.get(t.typename)
        if n is None:
            raise _Unsupported(t.typename)
        return _pad(off, n, gaps) + n
    if isinstance(t, d.AbstractString):
        if isinstance(t, d.AbstractWString):
            raise _Unsupported("wstring")
        return _pad(off, 4, gaps) + 4 + _str_len(value) + 1
    if isinstance(t, d.NamespacedType):
        return _struct_end(value, off, gaps)
    if isinstance(t, d.AbstractNestedType):  # Array, UnboundedSequence, BoundedSequence
        if not isinstance(t, d.Array):
            off = _pad(off, 4, gaps) + 4
        vt = t.value_type
        n = len(value)
        if n == 0:
            return off
        if isinstance(vt, d.BasicType):
            size = _BASIC_SIZES.get(vt.typename)
            if size is None:
                raise _Unsupported(vt.typename)
            return _pad(off, size, gaps) + size * n
        for item in value:
            off = _size_of(vt, item, off, gaps)
        return off
    raise _Unsupported(type(t).__name__)


def _struct_end(msg: Any, off: int, gaps: list[tuple[int, int]]) -> int:
    types = getattr(type(msg), "SLOT_TYPES", None)
    if types is None:
        raise _Unsupported(type(msg).__name__)
    if not types:  # empty structure: rosidl's one uint8 member
        return off + 1
    for t, slot in zip(types, msg.__slots__, strict=False):
        off = _size_of(t, getattr(msg, slot), off, gaps)
    return off


def cdr_layout(msg: Any) -> tuple[int, list[tuple[int, int]]] | None:
    """(length incl. the 4-byte encapsulation header, alignment gaps as (offset, length) after the
    header) of ``msg`` CDR-serialized, or None when a type is not covered."""
    gaps: list[tuple[int, int]] = []
    try:
        return 4 + _struct_end(msg, 0, gaps), gaps
    except _Unsupported:
        return None


def clean_serialized(msg: Any, data: bytes) -> bytes:
    """rclpy's serialize_message returns rmw's size *estimate* (an upper bound) with uninitialized bytes
    in the tail and in the alignment gaps. Return the exact CDR bytes - the length a DDS subscriber
    receives - with zero padding, so equal messages give equal bytes. ``data`` unchanged if the type
    is not covered."""
    layout = cdr_layout(msg)
    if layout is None or layout[0] > len(data):
        return data
    n, gaps = layout
    out = bytearray(memoryview(data)[:n])
    for off, p in gaps:
        out[4 + off : 4 + off + p] = bytes(p)
    return bytes(out)
