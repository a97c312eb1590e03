"""facecast wire protocol (v2; v1 packets still decode), sans-I/O: bytes in, packets out (spec: docs/protocol.md)."""

from .auth import (FrameSigner, ReplayWindow, SequenceExtender, derive_connection_key,
                   derive_frame_key, derive_stream_key, handshake_proof, sign_frame, verify_frame,
                   verify_proof)
from .calibration import CalibrationPacket
from .errors import (AuthError, BadMagic, BadTag, FieldOutOfRange, MalformedBody, MessageTooLarge,
                     MissingTag, ProtocolError, Replay, StreamTruncated, TrailingBytes, Truncated,
                     UnknownPacketType, UnsupportedVersion, VersionMismatch)
from .frame import FrameFlag, FramePacket, HeadPose, unwrap
from .layout import EXPRESSION, N_MARKERS, REFERENCE, FaceMetrics, Marker
from .packets import decode, encode
from .receiver import AcceptedFrame, FrameReceiver, ImplausibleJump, NotAFrame, StaleFrame
from .session import (MAX_MESSAGE_SIZE, Auth, AuthOk, Bye, Error, ErrorCode, Hello, MessageReader,
                      Recalibrate, Status, StatusRequest, Subscribe, Unsubscribe, Welcome,
                      frame_message, negotiate)
from .stream import StreamRecord, StreamWriter, iter_records, iter_stream
from .wire import CURRENT_VERSION, SESSION_VERSIONS, SUPPORTED_VERSIONS, PacketType, Version

__all__ = [n for n in dir() if not n.startswith("_")]
