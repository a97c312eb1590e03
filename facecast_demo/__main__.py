from facecast_demo.cli import main

raise SystemExit(main())
