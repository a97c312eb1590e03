from tracker_server.cli import main

raise SystemExit(main())
