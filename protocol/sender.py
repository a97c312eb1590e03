"""The sending side's frame logic, sans-I/O: packets in, datagram bytes out.

The mirror of :mod:`protocol.receiver`. ``FrameSender.frame`` gives a tracked
frame the next index of the session's frame counter, writes that index's low
16 bits as the wire sequence number (receivers extend it back, SRTP style),
keeps the packet's optional blocks (head pose, eyes) as they are, and encodes
the bytes before the tag once (and once more for each set of negotiated parts a
receiver left out). The result, an :class:`OutgoingFrame`, is then
signed per destination:

- live sessions: each connection's key (``derive_connection_key``, from both
  handshake nonces), through that connection's :class:`~protocol.auth.FrameSigner`;
- stream files and rooms: the session's stream key (``derive_stream_key``), so
  no recorded frame verifies in a live session and any key holder can check it.

The counter starts at ``first_index`` and only moves forward, so within one
session id no index, and so no tag under any key, is ever used twice. Without
a key the frames carry no tag and every destination gets the same bytes.
"""

from __future__ import annotations

from .auth import FrameSigner, derive_stream_key
from .frame import ALL_EXTENSIONS, SEQ_MOD, FramePacket, encode_frame


class OutgoingFrame:
    """One numbered frame, encoded once, ready to sign for each destination.

    Attributes
    ----------
    index : int
        The frame's full (64-bit) index in the session; the wire carries ``index % 2**16``.
    body : bytes
        The packet bytes up to the tag (with a key: the AUTH flag set, no tag yet;
        without: the whole datagram).
    keyed : bool
        True when frames are signed.
    """

    __slots__ = ("_bodies", "_packet", "_stream", "_stream_signer", "body", "index", "keyed")

    def __init__(
        self, index: int, body: bytes, stream_signer: FrameSigner | None, packet: FramePacket | None = None
    ):
        self.index = index
        self.body = body
        self.keyed = stream_signer is not None
        self._stream_signer = stream_signer
        self._stream: bytes | None = None
        self._packet = packet  # to encode the variants without optional parts
        self._bodies: dict[int, bytes] | None = None

    def body_for(self, extensions: int) -> bytes:
        """The bytes before the tag for a receiver that decodes the optional parts in
        ``extensions`` (FrameFlag bits); each variant is encoded once."""
        p = self._packet
        if p is None or not p.flags() & ALL_EXTENSIONS & ~extensions:
            return self.body
        missing = ALL_EXTENSIONS & ~extensions
        bodies = self._bodies
        if bodies is None:
            bodies = self._bodies = {}
        body = bodies.get(missing)
        if body is None:
            body = bodies[missing] = encode_frame(p.without(missing), with_tag=self._stream_signer is None)
        return body

    def for_connection(self, signer: FrameSigner | None, extensions: int = ALL_EXTENSIONS) -> bytes | None:
        """The datagram for one live connection, signed with its key.

        ``signer`` is the connection's (None for one without a key); ``extensions`` the
        optional parts it asked for in its SUBSCRIBE (the others are left out). Returns
        None when frames are signed but the connection has no key yet: it must not be
        sent one.
        """
        body = self.body_for(extensions)
        if self._stream_signer is None:
            return body
        if signer is None:
            return None
        return signer.sign(self.index, body)

    def for_stream(self) -> bytes:
        """The bytes for a stream file or a room: signed with the session's stream key
        (computed once however many consumers ask)."""
        data = self._stream
        if data is None:
            signer = self._stream_signer
            data = self._stream = self.body if signer is None else signer.sign(self.index, self.body)
        return data


class FrameSender:
    """Frame numbering and signing for one sending session.

    Parameters
    ----------
    session_id : bytes
        The 8-byte session id: with a key, the stream key is derived from it.
    psk : bytes or None
        Pre-shared key. With a key every frame is signed (per connection, and under the
        stream key for recordings); without one no frame carries a tag.
    first_index : int
        Index of the first frame (a WELCOME sent before any frame announces it).
    """

    def __init__(self, session_id: bytes, psk: bytes | None = None, *, first_index: int = 0):
        if len(session_id) != 8:
            raise ValueError("session_id must be 8 bytes")
        if first_index < 0:
            raise ValueError(f"first_index must be >= 0, got {first_index}")
        self.session_id = session_id
        self.psk = psk
        self._stream_signer = FrameSigner(derive_stream_key(psk, session_id)) if psk is not None else None
        self._next = first_index
        self.sent = 0  # frames numbered by this sender

    @property
    def keyed(self) -> bool:
        """True when frames are signed."""
        return self._stream_signer is not None

    @property
    def next_index(self) -> int:
        """Index the next frame gets (WELCOME's ``first_index`` for a client joining now)."""
        return self._next

    def advance_to(self, index: int) -> None:
        """Move the counter forward to ``index`` (e.g. to continue a counter kept elsewhere).

        It never moves back: an index used once under a key must never be used again.
        """
        if index < self._next:
            raise ValueError(f"the frame counter only moves forward: {index} < {self._next}")
        self._next = index

    def frame(self, packet: FramePacket) -> OutgoingFrame:
        """Number ``packet`` (its own seq and tag are ignored) and encode it for sending."""
        index = self._next
        self._next = index + 1
        self.sent += 1
        packet = packet._replace(seq=index % SEQ_MOD, tag=None)
        body = encode_frame(packet, with_tag=self._stream_signer is None)
        return OutgoingFrame(index, body, self._stream_signer, packet)
