"""The animation client's options: parsed once from the command line, then frozen.

:func:`ClientOptions.from_namespace` is the one place that reads an
``argparse.Namespace`` and the one place that checks how options combine
(``--headless`` with ``--no-window``, ``--screenshot-dir`` without
``--headless``, ...). Everything after it takes a :class:`ClientOptions` or the
part of it that it needs: the input (:class:`SourceOptions`), the faces
(:class:`FaceOptions`), the playback (:class:`PlaybackOptions`), the display
and files written (:class:`DisplayOptions`), the avatar-app outputs
(:class:`interop.outputs.OutputSpec`, as the daemon's) and a NATS room's settings (:class:`RoomOptions`).

The small argparse ``type=`` parsers of the command line live here too, so a
value is checked where its field is defined.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Union

from facecast_common.errors import UserError
from interop.outputs import OutputSpec

if TYPE_CHECKING:
    from animation_client.playback.timeline import PlaybackConfig
    from protocol.rooms import NatsCredentials, RoomUrl

__all__ = [
    "ClientOptions",
    "DisplayOptions",
    "FaceOptions",
    "PlaybackOptions",
    "RoomOptions",
    "SourceOptions",
    "UsageError",
    "bounded_int",
    "connect_target",
    "host_port",
    "non_negative_float",
    "positive_int",
]

FaceChoice = Literal["cartoon", "morph", "both"]
CartoonShape = Literal["standard", "narrow", "wide"]
HostPort = tuple[str, int]
ConnectTarget = Union[HostPort, "RoomUrl"]


class UsageError(UserError):
    """Options that do not go together: reported as argparse's usage error (exit status 2)."""


# --------------------------------------------------------------------------- value parsers


def host_port(text: str) -> HostPort:
    """``HOST:PORT`` (``[v6]:PORT`` too) as ``(host, port)``; argparse.ArgumentTypeError if not."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port {port!r} is not a number") from None
    if not 1 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port {p} is not in 1..65535")
    return host.strip("[]"), p


def connect_target(text: str) -> ConnectTarget:
    """HOST:PORT of a daemon, or a room URL (protocol.rooms.RoomUrl)."""
    if "://" in text:
        from protocol.rooms import RoomError, parse_room_url

        try:
            return parse_room_url(text)
        except RoomError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return host_port(text)


def positive_int(text: str) -> int:
    """A whole number above zero; argparse.ArgumentTypeError otherwise."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{v} must be positive")
    return v


def bounded_int(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type for whole numbers in [lo, hi] (grids and windows beyond it cannot render)."""

    def parse(text: str) -> int:
        v = positive_int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{v} is not in {lo}..{hi}")
        return v

    return parse


def non_negative_float(text: str) -> float:
    """A finite number, zero or more; argparse.ArgumentTypeError otherwise."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v >= 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number, not negative")
    return v


# --------------------------------------------------------------------------- the options


@dataclass(frozen=True)
class SourceOptions:
    """Where frames come from: exactly one of ``connect``, ``stream`` and ``fap``."""

    connect: ConnectTarget | None = None  # (host, port) of a daemon, or a room URL
    stream: str | None = None  # a stream file, "-" for a pipe on stdin
    fap: str | None = None  # an MPEG-4 FAP text file
    psk_file: str | None = None
    wait: bool = False  # keep retrying the first connection
    speed: float = 1.0  # stream file playback speed factor
    fast: bool = False  # step the clock 1/fps per frame

    @property
    def files(self) -> tuple[str, ...]:
        """The input files being played (not a pipe), for checks against outputs."""
        return tuple(x for x in (self.stream, self.fap) if x and x != "-")


@dataclass(frozen=True)
class FaceOptions:
    """Which faces to draw and how."""

    face: FaceChoice = "both"
    texture: str | None = None
    points: str | None = None
    cartoon_shape: CartoonShape = "standard"
    grid: int = 80  # morph grid cells per side
    size: int = 512  # pixels per face
    seed: int | None = None  # random blinks
    head_motion: bool = True  # follow the stream's head pose
    edit_points: bool = False  # start in point edit mode

    @property
    def cartoon(self) -> bool:
        """True when the cartoon face is shown."""
        return self.face in ("cartoon", "both")

    @property
    def morph(self) -> bool:
        """True when the morphed photo face is shown."""
        return self.face in ("morph", "both")


@dataclass(frozen=True)
class PlaybackOptions:
    """Jitter buffer, hold and ease, and the display rate."""

    jitter_ms: float | None = None  # None: adaptive
    hold_s: float = 1.5
    ease_s: float = 1.0
    fps: int = 60

    def config(self) -> PlaybackConfig:
        """The playback's configuration (seconds)."""
        from animation_client.playback.timeline import PlaybackConfig

        delay = None if self.jitter_ms is None else self.jitter_ms / 1000
        return PlaybackConfig(delay_s=delay, hold_s=self.hold_s, ease_s=self.ease_s)


@dataclass(frozen=True)
class DisplayOptions:
    """The loop: a window, an offscreen surface or none, and what is written as it runs."""

    headless: bool = False
    no_window: bool = False
    frames: int | None = None  # stop after N display frames
    screenshot_dir: str | None = None
    screenshot_every: int = 1
    dump_jsonl: str | None = None
    overlay: bool | None = None  # None: on in a window, off headless

    def overlay_shown(self) -> bool:
        """Whether the overlay starts shown (key O toggles it)."""
        return self.overlay if self.overlay is not None else not self.headless


@dataclass(frozen=True)
class RoomOptions:
    """A NATS room: places and broker credentials (the files as given, and ``credentials``
    as read from them by the command line before the room is joined)."""

    performers: int | None = None
    credentials: NatsCredentials | None = None
    nats_user: str | None = None
    nats_password_file: str | None = None
    nats_token_file: str | None = None
    nats_creds: str | None = None
    nats_nkey: str | None = None


@dataclass(frozen=True)
class ClientOptions:
    """Everything the client was asked to do, checked."""

    source: SourceOptions = field(default_factory=SourceOptions)
    faces: FaceOptions = field(default_factory=FaceOptions)
    playback: PlaybackOptions = field(default_factory=PlaybackOptions)
    display: DisplayOptions = field(default_factory=DisplayOptions)
    outputs: OutputSpec = field(default_factory=OutputSpec)
    room: RoomOptions = field(default_factory=RoomOptions)

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> ClientOptions:
        """The options of a parsed ``animation-client`` command line; UsageError if they clash."""
        options = cls(
            source=SourceOptions(
                connect=ns.connect,
                stream=ns.stream,
                fap=ns.fap,
                psk_file=ns.psk_file,
                wait=ns.wait,
                speed=ns.speed,
                fast=ns.fast,
            ),
            faces=FaceOptions(
                face=ns.face,
                texture=ns.texture,
                points=ns.points,
                cartoon_shape=ns.cartoon_shape,
                grid=ns.grid,
                size=ns.size,
                seed=ns.seed,
                head_motion=not ns.no_head_pose,
                edit_points=ns.edit_points,
            ),
            playback=PlaybackOptions(jitter_ms=ns.jitter_ms, hold_s=ns.hold_s, ease_s=ns.ease_s, fps=ns.fps),
            display=DisplayOptions(
                headless=ns.headless,
                no_window=ns.no_window,
                frames=ns.frames,
                screenshot_dir=ns.screenshot_dir,
                screenshot_every=ns.screenshot_every,
                dump_jsonl=ns.dump_jsonl,
                overlay=ns.overlay,
            ),
            outputs=OutputSpec(
                vmc_out=(ns.vmc_out,) if ns.vmc_out else (),
                ifm_out=tuple(ns.ifm_out or ()),
                vts=tuple(ns.vts or ()),
                vts_token=ns.vts_token,
                livelink_out=tuple(ns.livelink_out or ()),
                livelink_subject=ns.livelink_subject,
                livelink_fps=ns.livelink_fps,
                output_map=ns.vmc_map,
            ),
            room=RoomOptions(
                performers=ns.performers,
                nats_user=ns.nats_user,
                nats_password_file=ns.nats_password_file,
                nats_token_file=ns.nats_token_file,
                nats_creds=ns.nats_creds,
                nats_nkey=ns.nats_nkey,
            ),
        )
        options.check()
        return options

    def check(self) -> None:
        """Raise UsageError for options that exclude each other."""
        d = self.display
        if d.screenshot_dir and not d.headless:
            raise UsageError("--screenshot-dir needs --headless")
        if d.headless and d.no_window:
            raise UsageError("--headless and --no-window exclude each other")
        if self.source.speed <= 0:
            raise UsageError("--speed must be positive")
