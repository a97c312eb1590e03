"""Optional pre-shared-key authentication.

Handshake: both sides prove knowledge of the key over both nonces and the
session id (``handshake_proof``); nothing secret crosses the wire. In v2 the
proofs also cover the two values WELCOME carries for the frame path (the
daemon's frame counter and UDP port), so a client knows they came from the
key holder.

Frames: the tag is the first 8 bytes of HMAC-SHA256 under a frame key,
computed over the 64-bit frame index followed by the packet bytes up to the
tag (with the AUTH flag set).

- v2 (live sessions): the key is per connection, derived from the key, the
  session id and *both handshake nonces* (``derive_connection_key``), and the
  index is the daemon's frame counter, which never restarts within a session
  id. No frame sent to one connection, or recorded, verifies for another, and
  no index repeats under one key.
- Stream files are signed under a key of their own (``derive_stream_key``),
  so a recording cannot be replayed into a live session.
- v1 (old recordings only): one key per session id, ``derive_frame_key``.

Receivers reject any index already accepted (``ReplayWindow``).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import struct

from facecast_common.errors import UserError

from .errors import BadTag, MissingTag, Replay
from .frame import SEQ_MOD, TAG_SIZE, FramePacket, encode_frame

INDEX = struct.Struct(">Q")


PORT = struct.Struct(">H")
MAX_KEY_FILE = 4096  # a pre-shared key is a few dozen bytes
KEYGEN_HINT = 'python -c "import secrets; print(secrets.token_urlsafe(32))" > KEYFILE'


class KeyFileError(UserError, ValueError):
    """A pre-shared key file that cannot be used; the message names the file and the fix."""


class KeyFileTooLarge(KeyFileError):
    """A key file larger than :data:`MAX_KEY_FILE` (a video or a device given by mistake)."""


def key_from_file(path: str | os.PathLike[str], data: bytes) -> bytes:
    """The pre-shared key in the bytes of the key file ``path``: without a trailing newline.

    The caller reads the file (at most :data:`MAX_KEY_FILE` + 1 bytes, so ``/dev/zero``
    or a video given by mistake neither hangs nor fills memory:
    facecast_common.key_files.load_psk, the one loader of every command that takes
    ``--psk-file``); this checks what was read, so they all accept and refuse the same files.

    Parameters
    ----------
    path : str or path-like
        The key file, for the messages.
    data : bytes
        What was read from it.

    Returns
    -------
    bytes
        The key (never empty, never only whitespace).

    Raises
    ------
    KeyFileError
        A one-line message naming the file and what to do: the file is larger than
        :data:`MAX_KEY_FILE` bytes (:class:`KeyFileTooLarge`), empty or only whitespace.
    """
    if len(data) > MAX_KEY_FILE:
        raise KeyFileTooLarge(
            f"PSK file {path} is larger than {MAX_KEY_FILE} bytes: not a key "
            f"file (a key is a few dozen bytes, e.g. `{KEYGEN_HINT}`)"
        )
    key = data.rstrip(b"\r\n")
    if not key.strip():
        what = "is empty" if not data else "is empty (only whitespace)"
        raise KeyFileError(f"PSK file {path} {what}: put the shared key in it (e.g. `{KEYGEN_HINT}`)")
    return key


def derive_frame_key(psk: bytes, session_id: bytes) -> bytes:
    """v1 frame key (one per session id): only for verifying old v1 recordings."""
    return hmac.new(psk, b"facecast v1 frame key\0" + session_id, hashlib.sha256).digest()


def derive_connection_key(psk: bytes, session_id: bytes, client_nonce: bytes, server_nonce: bytes) -> bytes:
    """v2 frame key of one connection: fresh nonces on both sides make it unique to it."""
    return hmac.new(
        psk, b"facecast v2 frame key\0" + session_id + client_nonce + server_nonce, hashlib.sha256
    ).digest()


def derive_stream_key(psk: bytes, session_id: bytes, version: int = 2) -> bytes:
    """Key of the frames in a stream file recorded in session ``session_id``."""
    if version < 2:
        return derive_frame_key(psk, session_id)
    return hmac.new(psk, b"facecast v2 stream key\0" + session_id, hashlib.sha256).digest()


def handshake_proof(
    psk: bytes,
    role: str,
    client_nonce: bytes,
    server_nonce: bytes,
    session_id: bytes,
    *,
    version: int = 2,
    first_index: int = 0,
    udp_port: int = 0,
) -> bytes:
    """Proof of the key for ``role`` ("client" or "server"); roles differ so proofs can't be reflected.

    v2 proofs also cover WELCOME's ``first_index`` and ``udp_port``.
    """
    if version < 2:
        msg = b"facecast v1 " + role.encode() + b"\0" + client_nonce + server_nonce + session_id
    else:
        msg = (
            b"facecast v2 "
            + role.encode()
            + b"\0"
            + client_nonce
            + server_nonce
            + session_id
            + INDEX.pack(first_index)
            + PORT.pack(udp_port)
        )
    return hmac.new(psk, msg, hashlib.sha256).digest()


def verify_proof(expected: bytes, got: bytes) -> bool:
    """True when ``got`` equals ``expected`` (constant-time: no timing leak of the proof)."""
    return hmac.compare_digest(expected, got)


def frame_tag(key: bytes, index: int, unsigned: bytes) -> bytes:
    """The 8-byte tag of a frame: HMAC-SHA256 under ``key`` over the 64-bit ``index`` and
    ``unsigned`` (the packet up to the tag), truncated."""
    return hmac.new(key, INDEX.pack(index) + unsigned, hashlib.sha256).digest()[:TAG_SIZE]


def sign_frame(key: bytes, index: int, packet: FramePacket) -> bytes:
    """Encode ``packet`` with a tag; ``index`` is the full sequence number (seq is its low 16 bits)."""
    if packet.seq != index % SEQ_MOD:
        packet = packet._replace(seq=index % SEQ_MOD)
    unsigned = encode_frame(packet, with_tag=False)
    return unsigned + frame_tag(key, index, unsigned)


def verify_frame(key: bytes, index: int, data: bytes, packet: FramePacket) -> None:
    """Check the tag of a decoded frame (constant-time compare); raise on failure."""
    if packet.tag is None:
        raise MissingTag(index)
    want = frame_tag(key, index, bytes(data[:-TAG_SIZE]))
    if not hmac.compare_digest(want, packet.tag):
        raise BadTag(index)


class FrameSigner:
    """Signs frames under one key with the HMAC state of the key precomputed (the per-frame
    cost of a connection-keyed fan-out is one copy and one update per subscriber)."""

    __slots__ = ("_mac",)

    def __init__(self, key: bytes) -> None:
        self._mac = hmac.new(key, digestmod=hashlib.sha256)

    def sign(self, index: int, unsigned: bytes) -> bytes:
        """``unsigned`` is ``encode_frame(packet, with_tag=False)`` with seq = index mod 2**16."""
        m = self._mac.copy()
        m.update(INDEX.pack(index))
        m.update(unsigned)
        return unsigned + m.digest()[:TAG_SIZE]


class SequenceExtender:
    """Extend 16-bit sequence numbers to a 64-bit index (RFC 3711 section 3.3.1 style).

    ``estimate`` guesses the index without committing; ``commit`` records an
    index once the frame it belongs to was accepted, so forged packets cannot
    move the estimate.
    """

    def __init__(self, highest: int | None = None) -> None:
        self.highest = highest

    def estimate(self, seq: int) -> int:
        """The full index a 16-bit ``seq`` most likely stands for (the one nearest the highest)."""
        if self.highest is None:
            return seq
        roc, s_l = divmod(self.highest, SEQ_MOD)
        half = SEQ_MOD // 2
        if s_l < half:
            v = roc - 1 if seq - s_l > half else roc
        else:
            v = roc + 1 if s_l - half > seq else roc
        return max(v, 0) * SEQ_MOD + seq

    def commit(self, index: int) -> None:
        """Record ``index`` as accepted (only the highest moves the estimate)."""
        if self.highest is None or index > self.highest:
            self.highest = index


class ReplayWindow:
    """Remember accepted indices within ``size`` of the highest; reject repeats and older."""

    def __init__(self, size: int = 256) -> None:
        self.size = size
        self.highest = -1
        self._bits = 0  # bit i set: index highest - i accepted

    def seen(self, index: int) -> bool:
        """True if ``index`` was accepted (and is still inside the window)."""
        if self.highest < 0 or index > self.highest:
            return False
        age = self.highest - index
        return age < self.size and bool(self._bits >> age & 1)

    def check(self, index: int) -> None:
        """Raise :class:`Replay` if ``index`` was accepted already or is older than the window."""
        if self.highest < 0 or index > self.highest:
            return
        age = self.highest - index
        if age >= self.size or self._bits >> age & 1:
            raise Replay(index)

    def accept(self, index: int) -> None:
        """:meth:`check` ``index``, then remember it."""
        self.check(index)
        if index > self.highest:
            shift = index - self.highest if self.highest >= 0 else 0
            self._bits = ((self._bits << shift) | 1) & ((1 << self.size) - 1)
            self.highest = index
        else:
            self._bits |= 1 << (self.highest - index)
