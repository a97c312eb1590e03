"""facecast demo: the tracker daemon on a synthetic performer and the client connected to it.

    python -m animation_client.demo               # window if a display is there, else video + contact sheet
    python -m animation_client.demo --seconds 20  # run longer
    python -m animation_client.demo --webcam      # the first camera instead of the synthetic performer
    python -m animation_client.demo --headless    # never open a window

(``scripts/demo`` sets the project up first, then runs this.) The daemon
(``tracker-server serve``) and the client (``animation-client``) run as
separate processes talking over loopback TCP + UDP, exactly as they would on
two machines. Ctrl-C stops both.

Modules: :mod:`~animation_client.demo.cli` (the command line),
:mod:`~animation_client.demo.live` (daemon and client as processes, then the
faces rendered offscreen), :mod:`~animation_client.demo.tracker_only` (the
in-process fallback), :mod:`~animation_client.demo.performer` (lining rows up
with the performer's frames), :mod:`~animation_client.demo.window` (the
performer window), :mod:`~animation_client.demo.media` (pictures and video) and
:mod:`~animation_client.demo.report` (what a run leaves behind); the daemon
and client run as children through :mod:`facecast_common.processes`.
"""
