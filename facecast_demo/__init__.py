"""facecast demo: the tracker daemon on a synthetic performer and the client connected to it.

    python -m facecast_demo               # window if a display is there, else video + contact sheet
    python -m facecast_demo --seconds 20  # run longer
    python -m facecast_demo --webcam      # the first camera instead of the synthetic performer
    python -m facecast_demo --headless    # never open a window

(``scripts/demo`` sets the project up first, then runs this.) The daemon
(``tracker-server serve``) and the client (``animation-client``) run as
separate processes talking over loopback TCP + UDP, exactly as they would on
two machines. Ctrl-C stops both.

Modules: :mod:`~facecast_demo.cli` (the command line),
:mod:`~facecast_demo.live` (daemon and client as processes, then the
faces rendered offscreen), :mod:`~facecast_demo.tracker_only` (the
in-process fallback), :mod:`~facecast_demo.performer` (lining rows up
with the performer's frames), :mod:`~facecast_demo.window` (the
performer window), :mod:`~facecast_demo.media` (pictures and video) and
:mod:`~facecast_demo.report` (what a run leaves behind); the daemon
and client run as children through :mod:`facecast_devtools.processes`.
"""
