from animation_client.cli import main

raise SystemExit(main())
