"""The wire codec: typed dataclasses <-> plain msgpack, validated on the way in.

Every message on every topic is one msgpack **map** with string keys, readable from any
language that has a msgpack library:

- header keys, on every message: ``type`` (str, the class name, e.g. ``"RGBDFrame"``),
  ``version`` (int, the schema version of that type), ``robot`` (str), ``scan`` (str),
  ``stamp`` (float, seconds since the Unix epoch), ``seq`` (int, per-publisher counter);
- one key per field of the message, named as in the dataclass, all present (optional
  fields may be ``nil``);
- numpy arrays as a map ``{"dtype": "<u2", "shape": [480, 640], "data": <bin>}``: a numpy
  dtype string, always little-endian, the shape, and the raw C-order bytes;
- nested records (an OBB, a wall, an object) as maps of their fields; lists as arrays;
  optional fields as ``nil`` when absent.

Decoding reads the payload against the schema of the type it names, one msgpack item at a time,
so that what the schema does not allow is never built: an unknown or repeated key is rejected
before its value is parsed, a map or list longer than its field allows before its first entry,
and a payload larger than its type can need, a bin longer than its type's largest array, or
more entries than :data:`MAX_MESSAGE_ITEMS` in one message, as soon as they show. It validates
the type name, the version (an int, exactly), every field's presence and type (a bool is not an
int), array dtypes, shapes (named dimensions such as ``H`` must agree within a record),
per-dimension and total size caps, finiteness of float arrays and scalars, scalar bounds, the
named value checks of :data:`ARRAY_CHECKS` (world bound, unit quaternions, positive sizes, rigid
poses) and a message's ``SIZE_FIELDS`` (an RGBDFrame's width and height against its arrays).
Whatever is wrong, the one error that escapes is :class:`MessageError`, with a message that
names the field and says what was expected and what came. Decoded arrays are read-only views of
the bytes read for them (no further copy).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct
import sys
import time
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

MAX_MESSAGE_BYTES = 256 * 1024 * 1024
"""Largest payload a decoder accepts (bytes)."""
MAX_ARRAY_DIM = 1 << 20
"""Largest size of any one array dimension."""
MAX_ARRAY_ELEMENTS = 64 * 1024 * 1024
"""Largest number of elements in one array."""
MAX_LIST_ITEMS = 100_000
"""Longest list field."""
MAX_STRING_CHARS = 65_536
"""Longest string field."""
MAX_MESSAGE_ITEMS = 1 << 17
"""Most map entries and list items in one message, all nesting levels together."""
MAX_COUNTER = 2**31 - 1
"""Largest iteration, sequence number, id or version counter (a signed 32-bit int)."""
MAX_STAMP_S = 4_102_444_800.0
"""Latest header stamp, seconds since the Unix epoch (2100-01-01T00:00:00Z); 0 is the earliest."""
WORLD_BOUND_M = 1e4
"""Largest absolute world coordinate (poses, paths, points, translations, box centres, layout), metres."""
QUATERNION_NORM_TOLERANCE = 1e-3
"""How far from 1 a rotation quaternion's norm may be; a quaternion further off is rejected, not normalised."""


class MessageError(ValueError):
    """A payload that is not a valid message: the only error a decoder raises."""


@dataclass(frozen=True)
class ArraySpec:
    """What an array field must look like on the wire."""

    dtype: str
    """numpy dtype name, e.g. ``"uint8"``; the wire carries its little-endian form."""
    shape: tuple[int | str | None, ...]
    """Per dimension: a fixed size, a name that must agree within the record, or None (any)."""
    finite: bool = True
    """Reject NaN and infinity (float dtypes only)."""
    check: str | None = None
    """Name of a further value check in :data:`ARRAY_CHECKS` (e.g. ``"world"``), or None."""


@dataclass(frozen=True)
class ScalarSpec:
    """Bounds of a numeric scalar field (inclusive; None = unbounded), or a str's allowed values."""

    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None


def array_field(dtype: str, shape: tuple[int | str | None, ...], *, finite: bool = True,
                optional: bool = False, default: Any = None, check: str | None = None) -> Any:
    """A dataclass field holding a numpy array of the given dtype and shape pattern.

    The default is ``default`` when given, None when ``optional``, else zeros (named and free
    dimensions of size 0). ``check`` names a value check of :data:`ARRAY_CHECKS` run on decode.
    """
    if check is not None and check not in ARRAY_CHECKS:
        raise ValueError(f"unknown array check {check!r}, expected one of {sorted(ARRAY_CHECKS)}")
    spec = ArraySpec(np.dtype(dtype).name, tuple(shape), finite, check)
    if optional:
        return field(default=None, metadata={"array": spec})
    if default is not None:
        value = np.asarray(default, dtype=dtype)
        return field(default_factory=value.copy, metadata={"array": spec})
    empty_shape = tuple(0 if not isinstance(d, int) else d for d in shape)
    return field(default_factory=lambda: np.zeros(empty_shape, dtype),
                 metadata={"array": spec})


def _within_world(values: np.ndarray) -> str | None:
    """Every value within ±WORLD_BOUND_M (NaN fails)."""
    if values.size and not (values.min() >= -WORLD_BOUND_M and values.max() <= WORLD_BOUND_M):
        return f"values must lie within ±{WORLD_BOUND_M:g} m, got [{values.min()}, {values.max()}]"
    return None


def _positive_size(values: np.ndarray) -> str | None:
    """Every value in (0, WORLD_BOUND_M]."""
    if values.size and not (values.min() > 0 and values.max() <= WORLD_BOUND_M):
        return f"values must lie in (0, {WORLD_BOUND_M:g}], got {values.tolist()}"
    return None


def _unit_quaternion(values: np.ndarray) -> str | None:
    """A (w, x, y, z) quaternion whose norm is 1 within QUATERNION_NORM_TOLERANCE."""
    largest = float(np.abs(values).max())
    norm = float(np.linalg.norm(values)) if largest <= 1.0 + QUATERNION_NORM_TOLERANCE else largest
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        return f"a rotation quaternion needs norm 1 ± {QUATERNION_NORM_TOLERANCE:g}, got {norm:.6g}"
    return None


def _rigid_transform(values: np.ndarray) -> str | None:
    """A (4, 4) pose: last row (0, 0, 0, 1), orthonormal rotation, translation within the world.

    In plain floats: a dozen numpy calls on a 4x4 cost more than the rest of a frame's decoding."""
    rows = values.tolist()
    if rows[3] != [0.0, 0.0, 0.0, 1.0]:
        return f"last row must be (0, 0, 0, 1), got {rows[3]}"
    rotation = [row[:3] for row in rows[:3]]
    if not all(abs(entry) <= 1.0 + QUATERNION_NORM_TOLERANCE for row in rotation for entry in row):
        return f"rotation entries must lie within ±1, got {rotation}"
    (a, b, c), (d, e, f), (g, h, k) = rotation  # columns (a, d, g), (b, e, h), (c, f, k)
    error = max(abs(a * a + d * d + g * g - 1), abs(b * b + e * e + h * h - 1), abs(c * c + f * f + k * k - 1),
                abs(a * b + d * e + g * h), abs(a * c + d * f + g * k), abs(b * c + e * f + h * k))
    determinant = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
    if not error <= QUATERNION_NORM_TOLERANCE or not determinant > 0:
        return f"rotation must be orthonormal and proper within {QUATERNION_NORM_TOLERANCE:g}, off by {error:.3g}"
    translation = [row[3] for row in rows[:3]]
    if not all(-WORLD_BOUND_M <= t <= WORLD_BOUND_M for t in translation):
        return f"values must lie within ±{WORLD_BOUND_M:g} m, got [{min(translation)}, {max(translation)}]"
    return None


@dataclass(frozen=True)
class ArrayCheck:
    """A named check of an array's values on decode."""

    check: typing.Callable[[np.ndarray], str | None]
    """Returns what is wrong, or None."""
    words: str
    """What it checks, for docs/messages.md."""


ARRAY_CHECKS = {
    "world": ArrayCheck(_within_world, f"within ±{WORLD_BOUND_M:g} m"),
    "positive": ArrayCheck(_positive_size, f"in (0, {WORLD_BOUND_M:g}]"),
    "unit_quaternion": ArrayCheck(_unit_quaternion, f"unit norm ± {QUATERNION_NORM_TOLERANCE:g}"),
    "rigid_transform": ArrayCheck(_rigid_transform, f"rigid, translation within ±{WORLD_BOUND_M:g} m"),
}
"""Value checks an array field may name (``array_field(..., check=name)``)."""


def bounded(default: Any, low: float | None = None, high: float | None = None) -> Any:
    """A dataclass scalar field with inclusive bounds checked on decode."""
    return field(default=default, metadata={"bounds": ScalarSpec(low, high)})


def one_of(default: str, *choices: str) -> Any:
    """A dataclass str field restricted to ``choices`` on decode."""
    return field(default=default, metadata={"bounds": ScalarSpec(choices=(default, *choices))})


@dataclass
class Header:
    """Metadata every message carries; publishers fill it in (see transport)."""

    robot: str = ""
    """Robot id (the namespace of per-robot topics)."""
    scan: str = ""
    """Scan id, so that a restarted service can tell old traffic from new."""
    stamp: float = 0.0
    """Seconds since the Unix epoch when the message was published."""
    seq: int = 0
    """Per-publisher sequence number."""


class Message:
    """Base of all top-level messages: a dataclass with a header, a type name and a version."""

    VERSION: ClassVar[int] = 1
    SIZE_FIELDS: ClassVar[dict[str, str]] = {}
    """Named array dimension -> the int field that must equal it (e.g. ``{"W": "width"}``)."""
    header: Header

    def stamped(self, robot: str, scan: str, seq: int) -> Message:
        """Fill the header for publishing (returns self)."""
        self.header.robot, self.header.scan = robot, scan
        self.header.seq, self.header.stamp = seq, time.time()
        return self


HEADER_KEYS = ("type", "version", "robot", "scan", "stamp", "seq")
"""Top-level wire keys every message carries."""
M = TypeVar("M", bound=Message)
REGISTRY: dict[str, type[Message]] = {}
"""Every message type by wire name."""


def message(cls: type) -> type:
    """Class decorator: make a dataclass message with a header and register it by name."""
    annotations = cls.__dict__.get("__annotations__", {})
    clash = set(annotations) & set(HEADER_KEYS)
    if clash:
        raise TypeError(f"{cls.__name__}: field names {sorted(clash)} are reserved header keys")
    if "header" not in annotations:
        cls.__annotations__ = {"header": Header, **annotations}
        cls.header = field(default_factory=Header)
    cls = dataclass(cls, kw_only=True)
    if cls.__name__ in REGISTRY:
        raise TypeError(f"message type {cls.__name__} registered twice")
    REGISTRY[cls.__name__] = cls
    return cls


def record(cls: type) -> type:
    """Class decorator for nested records (an OBB, a wall): a plain dataclass, no header."""
    return dataclass(cls)


# ---------------------------------------------------------------- encoding


def _encode_array(value: Any, spec: ArraySpec | None) -> dict:
    array = np.asarray(value, dtype=spec.dtype if spec else None)
    little = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
    array = np.ascontiguousarray(array, dtype=little)
    data = memoryview(array).cast("B") if array.size else b""
    return {"dtype": little.str, "shape": list(array.shape), "data": data}


@functools.cache
def _encoded_fields(cls: type) -> tuple[tuple[str, Any], ...]:
    """Name and metadata of each field of dataclass ``cls``."""
    return tuple((f.name, f.metadata) for f in dataclasses.fields(cls))


def _encode_value(value: Any, meta: Any = None) -> Any:
    spec = meta.get("array") if meta else None
    if value is None:
        return None
    if spec is not None or isinstance(value, np.ndarray):
        return _encode_array(value, spec)
    if dataclasses.is_dataclass(value):
        return {name: _encode_value(getattr(value, name), meta) for name, meta in _encoded_fields(type(value))}
    if isinstance(value, (list, tuple)):
        return [_encode_value(v) for v in value]
    if isinstance(value, dict):
        return {k: _encode_value(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def encode(msg: Message) -> bytes:
    """Serialise a message to its msgpack wire form (arrays cast to their declared dtypes).

    msgpack copies a bin twice (into its buffer, then into the bytes it returns), so a message's
    own arrays (a frame's megabytes) are written beside it: the other entries are packed as one
    map, and the payload is that map's entries, then each array's map, joined in one copy."""
    fields = [(name, meta) for name, meta in _encoded_fields(type(msg)) if name != "header"]  # its own keys
    arrays = {name: _encode_array(getattr(msg, name), meta["array"]) for name, meta in fields
              if "array" in meta and getattr(msg, name) is not None}
    entries = {"type": type(msg).__name__, "version": type(msg).VERSION,
               **{name: getattr(msg.header, name) for name, _ in _encoded_fields(Header)},
               **{name: _encode_value(getattr(msg, name), meta) for name, meta in fields if name not in arrays}}
    packed = msgpack.packb(entries, use_bin_type=True)
    if not arrays:
        return packed
    pieces = [_map_header(len(entries) + len(arrays)), memoryview(packed)[_MAP_HEADER_BYTES[packed[0]]:]]
    for name, array in arrays.items():  # as _encode_array makes it: dtype, shape, data
        pieces += [_array_prefix(name, array["dtype"]), msgpack.packb(array["shape"]), b"\xa4data",
                   _bin_header(len(array["data"])), array["data"]]
    return b"".join(pieces)


@functools.cache
def _array_prefix(name: str, dtype: str) -> bytes:
    """An array entry's wire form up to its shape: its key, a map of three, its dtype, the shape's key."""
    return msgpack.packb(name) + _map_header(3) + msgpack.packb("dtype") + msgpack.packb(dtype) + msgpack.packb("shape")


_MAP_HEADER_BYTES = {**{byte: 1 for byte in range(0x80, 0x90)}, 0xde: 3, 0xdf: 5}
"""Size of a msgpack map header by its first byte."""


def _map_header(entries: int) -> bytes:
    return msgpack.Packer().pack_map_header(entries)


def _bin_header(length: int) -> bytes:
    """A msgpack bin's header, as msgpack writes it (bin 8, 16 or 32)."""
    if length < 1 << 8:
        return bytes((0xC4, length))
    if length < 1 << 16:
        return b"\xc5" + length.to_bytes(2, "big")
    return b"\xc6" + length.to_bytes(4, "big")


# ---------------------------------------------------------------- decoding
#
# The decoder never lets msgpack build a value it has not asked for. A schema-driven reader
# walks the payload one item at a time: it reads a map's or an array's header, checks the
# count against what the schema allows there (and against the message's item budget) before
# reading one entry, rejects an unknown key before its value is parsed, and only hands whole
# values to msgpack for scalars, strs and bins, whose sizes it checks first against the caps of
# the message type.


def _fail(path: str, what: str) -> typing.NoReturn:
    raise MessageError(f"{path}: {what}")


def _describe(value: Any) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text[:40]}{'...' if len(text) > 40 else ''}"


def _kinds() -> tuple[str, ...]:
    """The msgpack kind of an item by its first byte."""
    kinds = ["int"] * 256
    for first, last, kind in ((0x80, 0x8f, "map"), (0x90, 0x9f, "array"), (0xa0, 0xbf, "str"),
                              (0xc0, 0xc0, "nil"), (0xc1, 0xc1, "invalid"), (0xc2, 0xc3, "bool"),
                              (0xc4, 0xc6, "bin"), (0xc7, 0xc9, "ext"), (0xca, 0xcb, "float"),
                              (0xd4, 0xd8, "ext"), (0xd9, 0xdb, "str"), (0xdc, 0xdd, "array"),
                              (0xde, 0xdf, "map")):
        kinds[first:last + 1] = [kind] * (last - first + 1)
    return tuple(kinds)


_KIND = _kinds()
"""msgpack kind of each first byte: int, map, array, str, nil, bool, bin, ext, float, invalid."""
_SIZED = {0xC4: 1, 0xC5: 2, 0xC6: 4, 0xD9: 1, 0xDA: 2, 0xDB: 4}
"""Items whose first byte is followed by a length of this many bytes, then that many bytes (bin, str)."""
_FIXED_SIZE = {0xC0: 1, 0xC2: 1, 0xC3: 1, 0xCA: 5, 0xCB: 9, 0xCC: 2, 0xCD: 3, 0xCE: 5, 0xCF: 9,
               0xD0: 2, 0xD1: 3, 0xD2: 5, 0xD3: 9}
"""Wire size of each scalar whose size its first byte fixes (nil, bools, floats, ints)."""
_CONSTANTS = {0xC0: None, 0xC2: False, 0xC3: True}
"""The one-byte scalars: nil, false, true."""
_UINT_WIDTH = {**{first: 0 for first in range(0x80)}, **{first: _FIXED_SIZE[first] - 1 for first in (0xCC, 0xCD, 0xCE)}}
"""Bytes after its first byte of each unsigned int form no larger than a uint32 (0: a positive fixint)."""
_COUNT_BYTES = {0xDC: 2, 0xDD: 4, 0xDE: 2, 0xDF: 4}
"""The width of an array 16/32 or map 16/32 header's count after its first byte."""


@dataclass(frozen=True)
class Limits:
    """What one message type's payload may hold, derived from its schema (see :func:`limits_of`)."""

    max_bytes: int
    """Largest legal payload of the type (bytes), at most MAX_MESSAGE_BYTES."""
    max_items: int
    """Most map entries and array items in all, at most MAX_MESSAGE_ITEMS."""
    max_bin_len: int
    """Longest bin: the type's largest array field (or bytes field), in bytes."""


_KEY_BYTES = 5 + 4 * MAX_STRING_CHARS
"""Largest wire size of a str (and so of a dict key), bytes."""


def _bound(hint: Any, meta: Any) -> tuple[int, int, int]:
    """(largest wire bytes, most items, longest bin) of a value of this field."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return _bound(next(a for a in typing.get_args(hint) if a is not type(None)), meta)
    if "array" in meta:
        spec: ArraySpec = meta["array"]
        sizes = [d if isinstance(d, int) else MAX_ARRAY_DIM for d in spec.shape]
        data = min(math.prod(sizes), MAX_ARRAY_ELEMENTS) * np.dtype(spec.dtype).itemsize
        return 64 + 9 * len(sizes) + data, 3 + len(sizes), data
    origin = typing.get_origin(hint)
    if origin is list:
        size, items, longest = _bound(typing.get_args(hint)[0], {})
        return 5 + MAX_LIST_ITEMS * size, MAX_LIST_ITEMS * (1 + items), longest
    if origin is dict:
        size, items, longest = _bound(typing.get_args(hint)[1], {})
        return 5 + MAX_LIST_ITEMS * (_KEY_BYTES + size), MAX_LIST_ITEMS * (1 + items), longest
    if dataclasses.is_dataclass(hint):
        return _record_bound(hint)
    if hint is str:
        return _KEY_BYTES, 0, 0
    if hint is bytes:
        return MAX_MESSAGE_BYTES, 0, MAX_MESSAGE_BYTES
    return 9, 0, 0


def _record_bound(cls: type) -> tuple[int, int, int]:
    size, items, longest = 5, 0, 0
    for name, hint, meta, _ in _plan(cls):
        if name == "header":
            continue
        field_size, field_items, field_longest = _bound(hint, meta)
        size, items, longest = size + 5 + len(name) + field_size, items + 1 + field_items, max(longest, field_longest)
    return size, items, longest


@functools.cache
def limits_of(cls: type[Message]) -> Limits:
    """The decoding limits of a message type: its largest legal payload, item count and bin."""
    size, items, longest = _record_bound(cls)
    header = 5 + 2 * _KEY_BYTES + 4 * 20
    return Limits(max_bytes=min(size + header, MAX_MESSAGE_BYTES),
                  max_items=min(items + len(HEADER_KEYS), MAX_MESSAGE_ITEMS),
                  max_bin_len=min(longest, MAX_MESSAGE_BYTES))


class _Reader:
    """A cursor over one payload that reads a msgpack item only when the schema asks for it.

    It walks the payload's item headers itself and hands msgpack the exact bytes of each scalar
    it asks for, so no part of the payload is copied (a frame's arrays are megabytes) and no
    value is built that the schema did not ask for."""

    def __init__(self, payload: bytes | bytearray | memoryview, max_bin_len: int, max_items: int):
        self._bytes = memoryview(payload).cast("B")
        self._offset = 0
        self._max_bin_len = max_bin_len
        self.items_left = self.max_items = max_items

    def kind(self, path: str) -> str:
        """The msgpack kind of the next item."""
        if self._offset >= len(self._bytes):
            _fail(path, "payload ends early")
        return _KIND[self._bytes[self._offset]]

    def at_end(self) -> bool:
        return self._offset == len(self._bytes)

    def _take(self, path: str, size: int) -> memoryview:
        """The next ``size`` bytes, moving past them."""
        start, end = self._offset, self._offset + size
        if end > len(self._bytes):
            _fail(path, "payload ends early")
        self._offset = end
        return self._bytes[start:end]

    def _length(self, path: str, width: int) -> int:
        return int.from_bytes(self._take(path, width), "big")

    def _header(self, kind: str, path: str, most: int | None, what: str, spend: int | None = None) -> int:
        found = self.kind(path)
        if found != kind:
            _fail(path, f"expected {what}, got a msgpack {found}")
        first = self._bytes[self._offset]
        self._offset += 1
        count = first & 0x0F if first < 0xA0 else self._length(path, _COUNT_BYTES[first])
        if most is not None and count > most:
            _fail(path, f"expected {what} of at most {most} entries, got {count}")
        self.items_left -= count if spend is None else min(count, spend)
        if self.items_left < 0:
            _fail(path, f"the message holds more than {self.max_items} map entries and list items")
        return count

    def map_header(self, path: str, most: int, what: str = "a map") -> int:
        return self._header("map", path, most, what)

    def array_header(self, path: str, most: int, what: str = "a list") -> int:
        return self._header("array", path, most, what)

    def record_header(self, path: str, keys: int, what: str) -> int:
        """A record's map header. Its count is not checked here: past ``keys`` entries some key
        must be unknown or repeated, and the caller rejects that key by name."""
        return self._header("map", path, None, what, spend=keys)

    def _scalar_bytes(self, path: str) -> memoryview:
        """The whole wire form of the next item, which must be a scalar within its size caps."""
        kind = self.kind(path)
        first = self._bytes[self._offset]
        if kind in ("map", "array", "ext", "invalid"):
            _fail(path, f"expected a scalar, got a msgpack {kind}")
        start = self._offset
        if kind == "str" and first <= 0xBF:
            length, most = first & 0x1F, 4 * MAX_STRING_CHARS
            self._offset += 1
        elif first in _SIZED:
            self._offset += 1
            length = self._length(path, _SIZED[first])
            most = self._max_bin_len if kind == "bin" else 4 * MAX_STRING_CHARS
        else:
            self._offset += _FIXED_SIZE.get(first, 1)
            length, most = 0, 0
        if length > most:
            _fail(path, f"a {kind} of {length} bytes exceeds the {most} allowed here")
        self._take(path, length)
        return self._bytes[start:self._offset]

    def scalar(self, path: str) -> Any:
        """The next item, which must not be a map or an array.

        The forms the encoder writes most (small ints, nil and bools, short strs, float64s) are
        read here; msgpack reads every other."""
        offset = self._offset
        first = self._bytes[offset] if offset < len(self._bytes) else None
        if first is not None and (first < 0x80 or first >= 0xE0):
            self._offset += 1
            return first if first < 0x80 else first - 0x100
        if first in _CONSTANTS:
            self._offset += 1
            return _CONSTANTS[first]
        if first == 0xCB:
            return struct.unpack(">d", self._take(path, 9)[1:])[0]
        if first is not None and 0xA0 <= first <= 0xBF:
            return str(self._take(path, 1 + (first & 0x1F))[1:], "utf-8")
        return msgpack.unpackb(self._scalar_bytes(path), raw=False)

    def binary(self, path: str) -> memoryview:
        """The next item, which must be a bin, as a view of the payload (no copy)."""
        kind = self.kind(path)
        if kind != "bin":
            _fail(path, f"expected bin, got a msgpack {kind}")
        first = self._bytes[self._offset]
        return self._scalar_bytes(path)[1 + _SIZED[first]:]

    def canonical_array(self, ndim: int) -> tuple[str, list[int], memoryview] | None:
        """An array map as the encoder writes it (keys dtype, shape, data in that order, a
        fixstr dtype, a fixarray of ``ndim`` uint dims, then the whole bin) read in one step:
        its dtype, shape and data (a view). None, without moving, when it is written any other
        way, is cut short or is over a budget: the caller then reads it item by item, which
        says what is wrong."""
        view = self._bytes
        head = bytes(view[self._offset:self._offset + 8])
        if len(head) < 8 or head[:7] != b"\x83\xa5dtype" or not 0xA0 <= head[7] <= 0xBF:
            return None
        offset = self._offset + 8 + (head[7] & 0x1F)
        dtype = str(view[self._offset + 8:offset], "utf-8")
        if view[offset:offset + 7] != b"\xa5shape" + bytes((0x90 | ndim,)):
            return None
        offset, shape = offset + 7, []
        for _ in range(ndim):
            width = _UINT_WIDTH.get(view[offset]) if offset < len(view) else None
            if width is None:
                return None
            shape.append(view[offset] if width == 0 else int.from_bytes(view[offset + 1:offset + 1 + width], "big"))
            offset += 1 + width
        kind = bytes(view[offset:offset + 6])
        if kind[:5] != b"\xa4data" or kind[5:] not in (b"\xc4", b"\xc5", b"\xc6"):
            return None
        start = offset + 6 + _SIZED[kind[5]]
        length = int.from_bytes(view[offset + 6:start], "big")
        if start + length > len(view) or length > self._max_bin_len or self.items_left < 3 + ndim:
            return None
        self.items_left -= 3 + ndim
        self._offset = start + length
        return dtype, shape, view[start:self._offset]

    def key(self, path: str) -> str:
        """The next map key, which must be a str."""
        offset = self._offset
        if offset < len(self._bytes) and 0xA0 <= self._bytes[offset] <= 0xBF:  # a fixstr, as keys are written
            return str(self._take(path, 1 + (self._bytes[offset] & 0x1F))[1:], "utf-8")
        kind = self.kind(path)
        if kind != "str":
            _fail(path, f"keys must be str, got a msgpack {kind}")
        return self.scalar(path)


@dataclass(frozen=True)
class _WireArray:
    """What an array field's wire form must be, worked out once per field (decoding is per frame)."""

    dtype: np.dtype
    """The little-endian dtype it travels as."""
    names: tuple[str, ...]
    """The dtype names that are accepted: its ``str`` and, for one-byte types, its name."""
    check_finite: bool
    check: typing.Callable[[np.ndarray], str | None] | None


@functools.cache
def _wire_array(spec: ArraySpec) -> _WireArray:
    dtype = np.dtype(spec.dtype).newbyteorder("<")
    return _WireArray(dtype, (dtype.str, dtype.name) if dtype.itemsize == 1 else (dtype.str,),
                      spec.finite and dtype.kind in "fc", ARRAY_CHECKS[spec.check].check if spec.check else None)


def _check_array(dtype: Any, shape: list[Any], data: memoryview, spec: ArraySpec, dims: dict[str, int],
                 path: str) -> np.ndarray:
    wire = _wire_array(spec)
    expected = wire.dtype
    if dtype not in wire.names:
        _fail(path, f"expected dtype {expected.str}, got {_describe(dtype)}")
    count = 1
    for i, (size, want) in enumerate(zip(shape, spec.shape, strict=True)):
        if type(size) is not int or not 0 <= size <= MAX_ARRAY_DIM:
            _fail(path, f"dim {i} must be an int in [0, {MAX_ARRAY_DIM}], got {_describe(size)}")
        if type(want) is int and size != want:
            _fail(path, f"dim {i} must be {want}, got {size} (shape {shape})")
        if type(want) is str and dims.setdefault(want, size) != size:
            _fail(path, f"dim {i} ({want}) is {size} but {want} = {dims[want]} elsewhere")
        count *= size
    if count > MAX_ARRAY_ELEMENTS:
        _fail(path, f"{count} elements exceed the cap of {MAX_ARRAY_ELEMENTS}")
    if len(data) != count * expected.itemsize:
        _fail(path, f"shape {shape} of {expected.str} needs {count * expected.itemsize} bytes, "
                    f"got {len(data)}")
    array = np.frombuffer(data, dtype=expected).reshape(shape)
    if wire.check_finite and count and not np.isfinite(array).all():
        _fail(path, "contains NaN or infinity")
    problem = wire.check(array) if wire.check else None
    if problem:
        _fail(path, problem)
    if sys.byteorder == "big" and expected.itemsize > 1:  # pragma: no cover - big-endian hosts
        array = array.astype(expected.newbyteorder("="))
    return array


ARRAY_KEYS = ("dtype", "shape", "data")
"""The keys of an array map."""


def _read_array(reader: _Reader, spec: ArraySpec, dims: dict[str, int], path: str) -> np.ndarray:
    canonical = reader.canonical_array(len(spec.shape))
    if canonical is not None:
        return _check_array(*canonical, spec, dims, path)
    what = "an array map with keys dtype, shape, data"
    if reader.map_header(path, len(ARRAY_KEYS), what) != len(ARRAY_KEYS):
        _fail(path, f"expected {what}")
    raw: dict[str, Any] = {}
    for _ in ARRAY_KEYS:
        key = reader.key(path)
        if key not in ARRAY_KEYS or key in raw:
            _fail(path, f"expected {what}, got key {_describe(key)}")
        if key == "shape":
            ndim = len(spec.shape)
            count = reader.array_header(f"{path}.shape", ndim, f"a shape of {ndim} dims {spec.shape}")
            if count != ndim:
                _fail(path, f"expected a shape of {ndim} dims {spec.shape}, got {count} dims")
            raw[key] = [reader.scalar(f"{path}.shape") for _ in range(count)]
        elif key == "data":
            raw[key] = reader.binary(f"{path}.data")
        else:
            raw[key] = reader.scalar(f"{path}.{key}")
    return _check_array(raw["dtype"], raw["shape"], raw["data"], spec, dims, path)


def _decode_scalar(raw: Any, kind: type, bounds: ScalarSpec | None, path: str) -> Any:
    if kind is bool:
        if type(raw) is not bool:
            _fail(path, f"expected bool, got {_describe(raw)}")
        return raw
    if kind is int:
        if type(raw) is not int:
            _fail(path, f"expected int, got {_describe(raw)}")
        value: Any = raw
    elif kind is float:
        if type(raw) not in (int, float):
            _fail(path, f"expected float, got {_describe(raw)}")
        value = float(raw)
        if not math.isfinite(value):
            _fail(path, f"must be finite, got {value}")
    elif kind is str:
        if type(raw) is not str or len(raw) > MAX_STRING_CHARS:
            _fail(path, f"expected str of at most {MAX_STRING_CHARS} chars, got {_describe(raw)}")
        if bounds and bounds.choices and raw not in bounds.choices:
            _fail(path, f"expected one of {bounds.choices}, got {raw!r}")
        return raw
    elif kind is bytes:
        if type(raw) is not bytes:
            _fail(path, f"expected bin, got {_describe(raw)}")
        return raw
    else:  # pragma: no cover - guarded by _plan
        _fail(path, f"unsupported scalar type {kind}")
    if bounds and ((bounds.low is not None and value < bounds.low)
                   or (bounds.high is not None and value > bounds.high)):
        _fail(path, f"{value} outside [{bounds.low}, {bounds.high}]")
    return value


@functools.cache
def _classify(hint: Any) -> tuple[str, Any]:
    """What a type hint reads as: ("optional", inner), ("list", item), ("dict", (key, value)),
    ("record", cls) or ("scalar", hint)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return "optional", next(a for a in args if a is not type(None))
    if origin is list:
        return "list", args[0]
    if origin is dict:
        return "dict", args
    return ("record" if dataclasses.is_dataclass(hint) else "scalar"), hint


def _read_typed(reader: _Reader, hint: Any, meta: Any, path: str, dims: dict[str, int]) -> Any:
    form, inner = _classify(hint)
    if form == "optional":
        if reader.kind(path) == "nil":
            return reader.scalar(path)
        form, inner = _classify(inner)
    if "array" in meta:
        return _read_array(reader, meta["array"], dims, path)
    if form == "scalar":
        return _decode_scalar(reader.scalar(path), inner, meta.get("bounds"), path)
    if form == "record":
        return _read_record(reader, inner, path)
    if form == "list":
        count = reader.array_header(path, MAX_LIST_ITEMS)
        return [_read_typed(reader, inner, {}, f"{path}[{i}]", {}) for i in range(count)]
    key_type, value_type = inner
    entries = {}
    for _ in range(reader.map_header(path, MAX_LIST_ITEMS)):
        key = _decode_scalar(reader.scalar(f"{path} key"), key_type, None, f"{path} key")
        if key in entries:
            _fail(f"{path}[{key!r}]", "appears twice")
        entries[key] = _read_typed(reader, value_type, {}, f"{path}[{key!r}]", {})
    return entries


def _is_optional(hint: Any) -> bool:
    return (typing.get_origin(hint) in (typing.Union, types.UnionType)
            and type(None) in typing.get_args(hint))


@functools.cache
def _plan(cls: type) -> list[tuple[str, Any, Any, bool]]:
    """Per field: name, type hint, metadata, required (every field that is not Optional)."""
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name], f.metadata, not _is_optional(hints[f.name]))
            for f in dataclasses.fields(cls)]


@functools.cache
def _fields_by_name(cls: type) -> dict[str, tuple[Any, Any, bool]]:
    return {name: (hint, meta, required) for name, hint, meta, required in _plan(cls) if name != "header"}


@functools.cache
def _required(cls: type) -> frozenset[str]:
    return frozenset(name for name, (_, _, required) in _fields_by_name(cls).items() if required)


def _read_record(reader: _Reader, cls: type, path: str, header: dict[str, Any] | None = None) -> Any:
    """A record's (or, with ``header``, a message's) map: every key known, every required one there."""
    fields = _fields_by_name(cls)
    allowed = len(fields) + (len(HEADER_KEYS) if header is not None else 0)
    dims: dict[str, int] = {}
    values: dict[str, Any] = {}
    for _ in range(reader.record_header(path, allowed, f"a {cls.__name__} map")):
        name = reader.key(path)
        if name in values or (header is not None and name in header):
            _fail(f"{path}.{name}", "appears twice")
        if name in fields:
            hint, meta, _ = fields[name]
            values[name] = _read_typed(reader, hint, meta, f"{path}.{name}", dims)
        elif header is not None and name in HEADER_KEYS:
            header[name] = _read_header_value(reader, name)
            if name == "version" and (type(header[name]) is not int or header[name] != cls.VERSION):
                _fail("version", f"{cls.__name__} v{cls.VERSION} expected, got {_describe(header[name])}")
        else:
            _fail(path, f"unknown key {_describe(name)}")
    if not _required(cls) <= values.keys():
        _fail(f"{path}.{min(_required(cls) - values.keys())}", "missing")
    for dim, name in getattr(cls, "SIZE_FIELDS", {}).items():
        if dim in dims and name in values and dims[dim] != values[name]:
            _fail(f"{path}.{name}", f"is {values[name]} but the arrays' {dim} is {dims[dim]}")
    return cls(**values)


HEADER_BOUNDS = {"robot": (str, None), "scan": (str, None), "stamp": (float, ScalarSpec(0.0, MAX_STAMP_S)),
                 "seq": (int, ScalarSpec(0, MAX_COUNTER))}
"""Type and bounds of each header key but ``type`` and ``version``."""


def _read_header_value(reader: _Reader, name: str) -> Any:
    raw = reader.scalar(name)
    if name in ("type", "version"):
        return raw
    kind, bounds = HEADER_BOUNDS[name]
    return _decode_scalar(raw, kind, bounds, name)


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Parse and validate a wire payload; ``expected`` restricts the accepted type.

    Raises MessageError (and nothing else) on any malformed, oversized or unexpected input.
    """
    try:
        return _decode(payload, expected)
    except MessageError:
        raise
    except Exception as exc:  # msgpack and numpy raise many types on hostile input
        raise MessageError(f"undecodable payload: {type(exc).__name__}: {exc}") from exc




def _leading_type_name(payload: memoryview) -> str | None:
    """The ``type`` value when it is the map's first key with a fixstr value, as the encoder writes it."""
    start = _MAP_HEADER_BYTES.get(payload[0]) if len(payload) else None
    if start is None or payload[start:start + 5] != b"\xa4type" or len(payload) < start + 6:
        return None
    first = payload[start + 5]
    if not 0xa0 <= first <= 0xbf:
        return None
    try:
        return bytes(payload[start + 6:start + 6 + (first - 0xa0)]).decode()
    except UnicodeDecodeError:
        return None


def _message_type(payload: bytes | bytearray | memoryview) -> type[Message]:
    """The registered type a payload names, found without building any value but ``type``."""
    name = _leading_type_name(memoryview(payload).cast("B"))
    if name is None:  # keys in another order than the encoder's: msgpack's own skip passes the others
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=True, max_buffer_size=max(len(payload), 1),
                                    max_bin_len=0, max_str_len=4 * MAX_STRING_CHARS, max_array_len=0,
                                    max_map_len=0, max_ext_len=0)
        unpacker.feed(payload)
        most = len(HEADER_KEYS) + max(len(_plan(c)) for c in REGISTRY.values())
        entries = unpacker.read_map_header()
        if entries > most:
            _fail("message", f"a message map of {entries} keys, at most {most} expected")
        for _ in range(entries):
            if unpacker.unpack() == "type":
                name = unpacker.unpack()
                break
            unpacker.skip()
        else:
            _fail("type", "missing")
    cls = REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        _fail("type", f"unknown message type {_describe(name)}")
    return cls


def _decode(payload: bytes | bytearray | memoryview, expected: type[M] | None) -> M:
    if len(payload) > MAX_MESSAGE_BYTES:
        _fail("message", f"{len(payload)} bytes exceed the cap of {MAX_MESSAGE_BYTES}")
    cls = _message_type(payload)
    name = cls.__name__
    if expected is not None and cls is not expected:
        _fail("type", f"expected {expected.__name__}, got {name}")
    limits = limits_of(cls)
    if len(payload) > limits.max_bytes:
        _fail("message", f"{len(payload)} bytes exceed the {limits.max_bytes} a {name} can need")
    reader = _Reader(payload, max_bin_len=limits.max_bin_len, max_items=limits.max_items)
    header: dict[str, Any] = {}
    msg = _read_record(reader, cls, name, header)
    if not reader.at_end():
        _fail("message", "trailing bytes after the message map")
    for key in HEADER_KEYS:
        if key not in header:
            _fail(key, "missing")
    msg.header = Header(robot=header["robot"], scan=header["scan"], stamp=header["stamp"], seq=header["seq"])
    return msg
