"""msgpack bodies and the small schema checks every message body goes through."""

from __future__ import annotations

import math

import msgpack

from .errors import FieldOutOfRange, MalformedBody, TrailingBytes

MAX_BODY = 65536


def pack_body(fields: dict) -> bytes:
    """The msgpack bytes of a message body (``bytes`` values as msgpack bin)."""
    return msgpack.packb(fields, use_bin_type=True)


def unpack_body(data: bytes, what: str) -> dict:
    """Decode a msgpack body of at most :data:`MAX_BODY` bytes into its map.

    ``what`` names the message in errors. Raises MalformedBody (too large, not
    msgpack, not a map, or past the size limits on strings, lists and maps) or
    TrailingBytes.
    """
    if len(data) > MAX_BODY:
        raise MalformedBody(what, f"body of {len(data)} bytes exceeds {MAX_BODY}")
    try:
        body = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=MAX_BODY,
            max_bin_len=MAX_BODY,
            max_array_len=4096,
            max_map_len=256,
            max_ext_len=0,
        )
    except msgpack.ExtraData as e:
        raise TrailingBytes(what, len(e.extra)) from None
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise MalformedBody(what, f"not a msgpack body ({type(e).__name__}: {e})") from None
    if not isinstance(body, dict):
        raise MalformedBody(what, f"body must be a map, got {type(body).__name__}")
    return body


class Fields:
    """Typed access to a decoded body; every failure names the field and value."""

    __slots__ = ("body", "what")

    def __init__(self, body: dict, what: str):
        self.body, self.what = body, what

    def _get(self, key, optional):
        if key not in self.body:
            if optional:
                return None
            raise MalformedBody(self.what, f"missing required field {key!r}")
        return self.body[key]

    def int(self, key, lo=None, hi=None, optional=False, default=None):
        """Field ``key`` as an int (not a bool) in ``[lo, hi]``; ``default`` when optional and absent."""
        v = self._get(key, optional)
        if v is None and optional:
            return default
        if not isinstance(v, int) or isinstance(v, bool):
            raise FieldOutOfRange(key, v, "an integer")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise FieldOutOfRange(key, v, f"[{lo}, {hi}]")
        return v

    def float(self, key, lo=None, hi=None, positive=False, optional=False, default=None):
        """Field ``key`` as a finite float (see :func:`check_float`); ``default`` when optional and absent."""
        v = self._get(key, optional)
        if v is None and optional:
            return default
        return check_float(key, v, lo, hi, positive)

    def str(self, key, max_len=256, optional=False, default=""):
        """Field ``key`` as a str of at most ``max_len`` characters."""
        v = self._get(key, optional)
        if v is None and optional:
            return default
        if not isinstance(v, str) or len(v) > max_len:
            raise FieldOutOfRange(key, v, f"a string of at most {max_len} characters")
        return v

    def bytes(self, key, size=None, max_len=1024, optional=False, default=b""):
        """Field ``key`` as bytes: exactly ``size`` long when given, never over ``max_len``."""
        v = self._get(key, optional)
        if v is None and optional:
            return default
        if not isinstance(v, bytes) or (size is not None and len(v) != size) or len(v) > max_len:
            want = f"{size} bytes" if size is not None else f"at most {max_len} bytes"
            raise FieldOutOfRange(key, v, want)
        return v

    def bool(self, key, optional=False, default=False):
        """Field ``key`` as a bool (0 and 1 are refused)."""
        v = self._get(key, optional)
        if v is None and optional:
            return default
        if not isinstance(v, bool):
            raise FieldOutOfRange(key, v, "true or false")
        return v

    def list(self, key, length=None, optional=False):
        """Field ``key`` as a list, of ``length`` entries when given; None when optional and absent."""
        v = self._get(key, optional)
        if v is None and optional:
            return None
        if not isinstance(v, list) or (length is not None and len(v) != length):
            raise FieldOutOfRange(key, v, f"a list of {length} entries" if length else "a list")
        return v

    def map(self, key, optional=False):
        """Field ``key`` as a map; None when optional and absent."""
        v = self._get(key, optional)
        if v is None and optional:
            return None
        if not isinstance(v, dict):
            raise FieldOutOfRange(key, v, "a map")
        return v


def check_float(key, v, lo=None, hi=None, positive=False) -> float:
    """``v`` as a float when it is a finite number (not a bool), in ``[lo, hi]`` and ``> 0``
    if ``positive``; FieldOutOfRange naming ``key`` otherwise."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FieldOutOfRange(key, v, "a finite number")
    if positive and v <= 0:
        raise FieldOutOfRange(key, v, "> 0")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise FieldOutOfRange(key, v, f"[{lo}, {hi}]")
    return float(v)


def check_point(key, v) -> tuple[float, float]:
    """``v``, an ``[x, y]`` list of finite numbers within +/-1e6, as an ``(x, y)`` tuple;
    FieldOutOfRange naming ``key`` otherwise."""
    if not isinstance(v, list) or len(v) != 2:
        raise FieldOutOfRange(key, v, "an [x, y] pair")
    return (check_float(key + "[0]", v[0], -1e6, 1e6), check_float(key + "[1]", v[1], -1e6, 1e6))
