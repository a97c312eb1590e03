"""``python -m tracker_server.synthetic SCENARIO OUT.avi``: render a scenario to a video file."""

from tracker_server.synthetic.performer import main

raise SystemExit(main())
