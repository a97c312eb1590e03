"""Command-line options for the avatar-app outputs, shared by ``tracker-server serve`` and
``animation-client``: declared here, read into an :class:`interop.outputs.OutputSpec`.
"""

from __future__ import annotations

from interop.outputs import OutputSpec

__all__ = ["add_app_arguments", "add_output_arguments", "output_spec"]


def add_app_arguments(g, also: bool = False) -> None:
    """``--ifm-out``, ``--vts``, ``--vts-token`` and the ``--livelink-*`` options on the
    argument group ``g``: the avatar-app outputs the daemon and the client take alike
    (``also``: the client's wording, where they come on top of its own display)."""
    from interop.ifacialmocap import DEFAULT_PORT as IFM_PORT
    from interop.livelink import DEFAULT_FPS, DEFAULT_SUBJECT
    from interop.livelink import DEFAULT_PORT as LIVELINK_PORT
    from interop.vtube_studio import DEFAULT_PORT as VTS_PORT

    first = "also send" if also else "send"

    def udp_target(flag: str, what: str, port: int) -> None:
        g.add_argument(
            flag,
            action="append",
            default=[],
            metavar="HOST[:PORT]",
            help=f"{first} {what} to HOST, port {port} unless given" + ("; may be repeated" if also else ""),
        )

    udp_target(
        "--ifm-out", "iFacialMocap frames (VSeeFace, VNyan, Warudo, VMagicMirror, VRCFaceTracking)", IFM_PORT
    )
    g.add_argument(
        "--vts",
        action="append",
        default=[],
        nargs="?",
        const=f"127.0.0.1:{VTS_PORT}",
        metavar="HOST[:PORT]",
        help=f"{'also ' if also else ''}drive VTube Studio as a plugin over its API (default 127.0.0.1:{VTS_PORT})",
    )
    g.add_argument(
        "--vts-token",
        metavar="FILE",
        help="where the VTube Studio plugin token is kept (default: facecast's folder in "
        "your user configuration folder)",
    )
    udp_target("--livelink-out", "Live Link Face packets (Unreal Engine, MetaHumans)", LIVELINK_PORT)
    g.add_argument(
        "--livelink-subject",
        default=DEFAULT_SUBJECT,
        metavar="NAME",
        help=f"the Live Link subject name Unreal shows (default {DEFAULT_SUBJECT})",
    )
    g.add_argument(
        "--livelink-fps",
        type=float,
        default=float(DEFAULT_FPS),
        metavar="FPS",
        help=f"the Live Link frame-time rate (default {DEFAULT_FPS}, as the iPhone app; 24, 25, 29.97, 30, ...)",
    )


def add_output_arguments(parser) -> None:
    """``--vmc-out``, ``--ifm-out``, ``--vts``, ``--vts-token``, ``--livelink-*`` and ``--map``
    (one TOML for all)."""
    from interop.vmc import DEFAULT_PORT as VMC_PORT

    g = parser.add_argument_group("avatar app outputs (docs/interop.md); each may be given several times")
    g.add_argument(
        "--vmc-out",
        action="append",
        default=[],
        metavar="HOST[:PORT]",
        help=f"send VMC protocol (VSeeFace, VNyan, Warudo, ...) to HOST, port {VMC_PORT} unless given",
    )
    add_app_arguments(g)
    g.add_argument(
        "--map",
        "--vmc-map",
        dest="output_map",
        metavar="FILE.toml",
        help="mapping overrides for every output (docs/interop.md)",
    )


def output_spec(ns) -> OutputSpec:
    """The outputs a parsed command line with :func:`add_output_arguments` asks for."""
    return OutputSpec(
        vmc_out=tuple(ns.vmc_out or ()),
        ifm_out=tuple(ns.ifm_out or ()),
        vts=tuple(ns.vts or ()),
        vts_token=ns.vts_token,
        livelink_out=tuple(ns.livelink_out or ()),
        livelink_subject=ns.livelink_subject,
        livelink_fps=ns.livelink_fps,
        output_map=ns.output_map,
    )
