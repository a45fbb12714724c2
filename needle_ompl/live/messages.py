"""OpenIGTLink message bodies: frozen values and their big-endian body bytes.

Each message type is a frozen dataclass holding the device name it travels under, its time
stamp (seconds since 1970; ``None`` when sending: stamped with the clock at encoding; 0.0 when
received without one) and its content. ``pack_body`` gives the body bytes and ``unpack_body``
reads them back, raising WireError("body_size") when the body's size does not fit its type.

Bodies (``igtl_*.h`` of the reference library, protocol 2):

* TRANSFORM, 48 B: 12 float32, the rotation's columns (R11 R21 R31, R12 R22 R32, R13 R23 R33)
  then the translation (TX TY TZ) in mm; the matrix's last row is implied (0 0 0 1).
* STRING: uint16 encoding (IANA MIBenum, 3 US-ASCII, 106 UTF-8), uint16 byte length, bytes.
* POINT, 136 B per point: name char[64], group char[32], RGBA uint8[4], position float32[3]
  (mm), radius float32 (mm), owner char[20].
* STATUS: uint16 code, int64 subcode, error name char[20], NUL-terminated text.
* POLYDATA: 10 uint32 (points; count and bytes of vertices, lines, polygons, triangle strips;
  attributes), points float32 xyz, each cell array as uint32 (n, i_0 .. i_{n-1}) ..., per
  attribute a 6-byte header (uint8 type: 0 scalar, 1 vector, 2 normal, 3 tensor, 4 RGBA, +0x10
  for cell data; uint8 components; uint32 tuples), the NUL-terminated names (padded to an even
  total), then each attribute's float32 data.
* GET_<TYPE> (GET_POLYDATA, GET_TRANS, ...): a request with an empty body.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from needle_ompl.live.header import TYPE_SIZE, WireError

_STRING_CODECS = {3: "ascii", 106: "utf-8"}
_TRANSFORM = struct.Struct(">12f")  # R11 R21 R31 R12 R22 R32 R13 R23 R33 TX TY TZ
POINT_SIZE = 136
_POINT = struct.Struct(">64s32s4B3ff20s")
_STATUS = struct.Struct(">Hq20s")
_POLY_HEADER = struct.Struct(">10I")
_ATTR_HEADER = struct.Struct(">BBI")
_ATTR_COMPONENTS = {1: 3, 2: 3, 3: 9, 4: 4}  # fixed component counts by attribute kind & 0x0F


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _name(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")


def _fixed(text: str, size: int, what: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > size:
        raise WireError("value", f"{what} {text!r} is longer than {size} bytes")
    return raw


def _exact(body: bytes, size: int, type_name: str) -> None:
    if len(body) != size:
        raise WireError("body_size", f"{type_name} body of {len(body)} bytes, expected {size}")


@dataclass(frozen=True, eq=False)
class Transform:
    """A 4x4 homogeneous transform (mm), e.g. a tip frame ``NeedleTipToReference``."""

    TYPE: ClassVar[str] = "TRANSFORM"
    device: str
    matrix: np.ndarray
    timestamp: float | None = None

    def __post_init__(self) -> None:
        m = np.array(self.matrix, dtype=float)
        if m.shape == (3, 4):
            m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
        if m.shape != (4, 4):
            raise WireError("value", f"TRANSFORM {self.device!r}: matrix of shape {m.shape}, expected 4x4")
        object.__setattr__(self, "matrix", _readonly(m))

    def pack_body(self) -> bytes:
        (a, b, c, x), (d, e, f, y), (g, h, i, z), _ = self.matrix.tolist()
        return _TRANSFORM.pack(a, d, g, b, e, h, c, f, i, x, y, z)

    @classmethod
    def unpack_body(cls, device: str, timestamp: float, body: bytes) -> Transform:
        _exact(body, _TRANSFORM.size, cls.TYPE)
        a, d, g, b, e, h, c, f, i, x, y, z = _TRANSFORM.unpack(body)
        return cls(device, [[a, b, c, x], [d, e, f, y], [g, h, i, z], [0.0, 0.0, 0.0, 1.0]], timestamp)


@dataclass(frozen=True)
class String:
    """Text, sent US-ASCII (3) when it is ASCII, else UTF-8 (106), unless ``encoding`` says."""

    TYPE: ClassVar[str] = "STRING"
    device: str
    text: str
    timestamp: float | None = None
    encoding: int | None = None

    def pack_body(self) -> bytes:
        encoding = self.encoding if self.encoding is not None else (3 if self.text.isascii() else 106)
        if encoding not in _STRING_CODECS:
            raise WireError("value", f"STRING {self.device!r}: encoding {encoding} is not 3 or 106")
        try:
            raw = self.text.encode(_STRING_CODECS[encoding])
        except UnicodeEncodeError as e:
            raise WireError("value", f"STRING {self.device!r}: text is not US-ASCII ({e.reason})") from e
        if len(raw) > 0xFFFF:
            raise WireError("value", f"STRING {self.device!r}: {len(raw)} bytes, at most 65535")
        return struct.pack(">HH", encoding, len(raw)) + raw

    @classmethod
    def unpack_body(cls, device: str, timestamp: float, body: bytes) -> String:
        if len(body) < 4:
            raise WireError("body_size", f"STRING body of {len(body)} bytes, at least 4")
        encoding, length = struct.unpack_from(">HH", body)
        _exact(body, 4 + length, cls.TYPE)
        if encoding not in _STRING_CODECS:
            raise WireError("value", f"STRING {device!r}: unknown encoding {encoding} (3 or 106 read)")
        try:
            text = body[4:].decode(_STRING_CODECS[encoding])
        except UnicodeDecodeError as e:
            raise WireError("value", f"STRING {device!r}: bytes are not {_STRING_CODECS[encoding]}") from e
        return cls(device, text, timestamp, encoding)


@dataclass(frozen=True)
class PointElement:
    """One POINT entry: position and radius in mm, colour as 4 bytes."""

    name: str
    position: tuple[float, float, float]
    group: str = ""
    rgba: tuple[int, int, int, int] = (255, 255, 255, 255)
    radius: float = 0.0
    owner: str = ""

    def pack(self) -> bytes:
        if len(self.rgba) != 4 or not all(0 <= c <= 255 for c in self.rgba):
            raise WireError("value", f"POINT {self.name!r}: rgba {self.rgba} is not 4 bytes")
        return _POINT.pack(_fixed(self.name, 64, "point name"), _fixed(self.group, 32, "point group"),
                           *self.rgba, *map(float, self.position), float(self.radius),
                           _fixed(self.owner, 20, "point owner"))

    @classmethod
    def unpack(cls, raw: bytes) -> PointElement:
        name, group, r, g, b, a, x, y, z, radius, owner = _POINT.unpack(raw)
        return cls(_name(name), (x, y, z), _name(group), (r, g, b, a), radius, _name(owner))


@dataclass(frozen=True)
class Points:
    """POINT: a list of named points (e.g. a moving target)."""

    TYPE: ClassVar[str] = "POINT"
    device: str
    points: tuple[PointElement, ...]
    timestamp: float | None = None

    def pack_body(self) -> bytes:
        return b"".join(p.pack() for p in self.points)

    @classmethod
    def unpack_body(cls, device: str, timestamp: float, body: bytes) -> Points:
        if len(body) % POINT_SIZE:
            raise WireError("body_size", f"POINT body of {len(body)} bytes, not a multiple of {POINT_SIZE}")
        return cls(device, tuple(PointElement.unpack(body[i:i + POINT_SIZE])
                                 for i in range(0, len(body), POINT_SIZE)), timestamp)


@dataclass(frozen=True)
class Status:
    """STATUS: code (1 OK; 0-19 in the protocol), subcode, error name, text."""

    TYPE: ClassVar[str] = "STATUS"
    device: str
    code: int
    text: str = ""
    subcode: int = 0
    error_name: str = ""
    timestamp: float | None = None

    def pack_body(self) -> bytes:
        return (_STATUS.pack(self.code, self.subcode, _fixed(self.error_name, 20, "status error name"))
                + self.text.encode("utf-8") + b"\0")

    @classmethod
    def unpack_body(cls, device: str, timestamp: float, body: bytes) -> Status:
        if len(body) < _STATUS.size:
            raise WireError("body_size", f"STATUS body of {len(body)} bytes, at least {_STATUS.size}")
        code, subcode, name = _STATUS.unpack_from(body)
        return cls(device, code, _name(body[_STATUS.size:]), subcode, _name(name), timestamp)


@dataclass(frozen=True, eq=False)
class Attribute:
    """A POLYDATA attribute: ``kind`` 0 scalar, 1 vector, 2 normal, 3 tensor, 4 RGBA (+0x10: per
    cell); ``data`` float (tuples, components)."""

    name: str
    data: np.ndarray
    kind: int = 0

    def __post_init__(self) -> None:
        d = np.array(self.data, dtype=float)
        d = d.reshape(-1, 1) if d.ndim == 1 else d
        fixed = _ATTR_COMPONENTS.get(self.kind & 0x0F)
        if d.ndim != 2 or (self.kind & 0x0F) > 4 or self.kind & ~0x1F or (fixed and d.shape[1] != fixed):
            raise WireError("value", f"POLYDATA attribute {self.name!r}: kind {self.kind} with data "
                                     f"of shape {d.shape}")
        object.__setattr__(self, "data", _readonly(d))


def _pack_cells(cells: tuple[tuple[int, ...], ...]) -> bytes:
    flat = [v for c in cells for v in (len(c), *c)]
    return np.asarray(flat, dtype=">u4").tobytes()


def _unpack_cells(raw: bytes, count: int, what: str) -> tuple[tuple[int, ...], ...]:
    flat = np.frombuffer(raw, dtype=">u4").tolist()
    cells, i = [], 0
    for _ in range(count):
        if i >= len(flat) or i + 1 + flat[i] > len(flat):
            raise WireError("body_size", f"POLYDATA {what}: {count} cells do not fit {len(raw)} bytes")
        cells.append(tuple(flat[i + 1:i + 1 + flat[i]]))
        i += 1 + flat[i]
    if i != len(flat):
        raise WireError("body_size", f"POLYDATA {what}: {len(raw)} bytes hold more than {count} cells")
    return tuple(cells)


@dataclass(frozen=True, eq=False)
class PolyData:
    """POLYDATA: points (n, 3) mm, cells as tuples of point indices, attributes."""

    TYPE: ClassVar[str] = "POLYDATA"
    device: str
    points: np.ndarray
    lines: tuple[tuple[int, ...], ...] = ()
    vertices: tuple[tuple[int, ...], ...] = ()
    polygons: tuple[tuple[int, ...], ...] = ()
    strips: tuple[tuple[int, ...], ...] = ()
    attributes: tuple[Attribute, ...] = ()
    timestamp: float | None = None

    def __post_init__(self) -> None:
        p = np.array(self.points, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "points", _readonly(p))
        for what in ("lines", "vertices", "polygons", "strips"):
            cells = tuple(tuple(int(i) for i in c) for c in getattr(self, what))
            if any(i < 0 or i >= len(p) for c in cells for i in c):
                raise WireError("value", f"POLYDATA {self.device!r}: {what} index outside {len(p)} points")
            object.__setattr__(self, what, cells)
        object.__setattr__(self, "attributes", tuple(self.attributes))

    def pack_body(self) -> bytes:
        sections = [_pack_cells(c) for c in (self.vertices, self.lines, self.polygons, self.strips)]
        counts = (len(self.vertices), len(self.lines), len(self.polygons), len(self.strips))
        head = _POLY_HEADER.pack(len(self.points), *(v for n, s in zip(counts, sections, strict=True)
                                                     for v in (n, len(s))), len(self.attributes))
        names = b"".join(_fixed(a.name, 255, "attribute name") + b"\0" for a in self.attributes)
        names += b"\0" * (len(names) % 2)
        heads = [_ATTR_HEADER.pack(a.kind, a.data.shape[1], a.data.shape[0]) for a in self.attributes]
        return b"".join([head, self.points.astype(">f4").tobytes(), *sections, *heads, names,
                         *(a.data.astype(">f4").tobytes() for a in self.attributes)])

    @classmethod
    def unpack_body(cls, device: str, timestamp: float, body: bytes) -> PolyData:
        if len(body) < _POLY_HEADER.size:
            raise WireError("body_size", f"POLYDATA body of {len(body)} bytes, at least {_POLY_HEADER.size}")
        npoints, *cell_sizes, nattr = _POLY_HEADER.unpack_from(body)
        at = _POLY_HEADER.size + 12 * npoints + sum(cell_sizes[1::2]) + _ATTR_HEADER.size * nattr
        if at > len(body):
            raise WireError("body_size", f"POLYDATA body of {len(body)} bytes, its counts need {at} or more")
        points = np.frombuffer(body, ">f4", 3 * npoints, _POLY_HEADER.size).reshape(-1, 3)
        at = _POLY_HEADER.size + 12 * npoints
        cells = []
        for (count, size), what in zip(zip(cell_sizes[::2], cell_sizes[1::2], strict=True),
                                       ("vertices", "lines", "polygons", "strips"), strict=True):
            cells.append(_unpack_cells(body[at:at + size], count, what))
            at += size
        heads = [_ATTR_HEADER.unpack_from(body, at + _ATTR_HEADER.size * i) for i in range(nattr)]
        at += _ATTR_HEADER.size * nattr
        names = body[at:].split(b"\0", nattr)[:nattr]
        if len(names) < nattr:
            raise WireError("body_size", f"POLYDATA body ends inside its {nattr} attribute names")
        name_bytes = sum(len(n) + 1 for n in names)
        at += name_bytes + name_bytes % 2
        attributes = []
        for (kind, ncomp, n), name in zip(heads, names, strict=True):
            ncomp = _ATTR_COMPONENTS.get(kind & 0x0F, ncomp)
            data = np.frombuffer(body[at:at + 4 * n * ncomp], ">f4")
            if data.size != n * ncomp:
                raise WireError("body_size", f"POLYDATA body ends inside attribute {_name(name)!r}")
            attributes.append(Attribute(_name(name), data.reshape(n, ncomp), kind))
            at += 4 * n * ncomp
        _exact(body, at, cls.TYPE)
        return cls(device, points, cells[1], cells[0], cells[2], cells[3], tuple(attributes), timestamp)


@dataclass(frozen=True)
class GetRequest:
    """A query ``GET_<of>`` with an empty body (PolyDataClient sends GET_POLYDATA)."""

    device: str
    of: str
    timestamp: float | None = None

    @property
    def TYPE(self) -> str:  # a property here, a class constant in the other messages
        return "GET_" + self.of

    def __post_init__(self) -> None:
        if not self.of or len(self.TYPE) > TYPE_SIZE:
            raise WireError("value", f"request type {self.TYPE!r} is not 5 to {TYPE_SIZE} characters")

    def pack_body(self) -> bytes:
        return b""

    @classmethod
    def unpack_body(cls, device: str, timestamp: float, body: bytes, of: str = "") -> GetRequest:
        _exact(body, 0, "GET_" + of)
        return cls(device, of, timestamp)


Message = Transform | String | Points | Status | PolyData | GetRequest
#: body readers by header type (GET_* handled apart)
BODY_TYPES: dict[str, type[Transform] | type[String] | type[Points] | type[Status] | type[PolyData]] = {
    c.TYPE: c for c in (Transform, String, Points, Status, PolyData)}
