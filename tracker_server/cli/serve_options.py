"""What ``tracker-server serve`` was asked to do, as one frozen value.

The parsed command line is read once, here; everything ``serve`` builds below
(the pipeline, the outputs, the room publisher) takes these typed fields, not
the argparse namespace.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from interop.outputs import OutputSpec
from tracker_server.cli.publishing import RoomFlags


@dataclass(frozen=True)
class ServeOptions:
    """The ``serve`` command line (defaults as its flags'; checked by ``serve.run``)."""

    source: str = "synthetic"
    listen: str = "127.0.0.1:7370"
    web: str | None = None
    web_dir: Path | None = None
    config: Path | None = None
    psk_file: Path | None = None
    record: Path | None = None
    recalibrate_countdown: float = 3.0
    record_video: Path | None = None
    write_config: Path | None = None
    preview: bool = False
    screenshot_dir: Path | None = None
    screenshot_every: int = 1
    max_clients: int = 32
    as_fast_as_possible: bool = False
    loop: bool = False
    size: str = "640x480"
    fps: float = 30.0
    no_mjpg: bool = False
    seed: int = 0
    no_head_pose: bool = False
    send_delay: float = 0.0
    outputs: OutputSpec = field(default_factory=OutputSpec)
    room: RoomFlags = field(default_factory=RoomFlags)

    @classmethod
    def from_namespace(cls, ns) -> ServeOptions:
        """The options of a parsed ``serve`` command line."""
        from interop.cli import output_spec

        return cls(
            source=ns.source,
            listen=ns.listen,
            web=ns.web,
            web_dir=ns.web_dir,
            config=ns.config,
            psk_file=ns.psk_file,
            record=ns.record,
            recalibrate_countdown=ns.recalibrate_countdown,
            record_video=ns.record_video,
            write_config=ns.write_config,
            preview=ns.preview,
            screenshot_dir=ns.screenshot_dir,
            screenshot_every=ns.screenshot_every,
            max_clients=ns.max_clients,
            as_fast_as_possible=ns.as_fast_as_possible,
            loop=ns.loop,
            size=ns.size,
            fps=ns.fps,
            no_mjpg=ns.no_mjpg,
            seed=ns.seed,
            no_head_pose=ns.no_head_pose,
            send_delay=ns.send_delay,
            outputs=output_spec(ns),
            room=RoomFlags(
                publish=ns.publish,
                room=ns.room,
                performer=ns.performer,
                nats_user=ns.nats_user,
                nats_password_file=ns.nats_password_file,
                nats_token_file=ns.nats_token_file,
                nats_creds=ns.nats_creds,
                nats_nkey=ns.nats_nkey,
            ),
        )
