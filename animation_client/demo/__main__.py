from animation_client.demo.cli import main

raise SystemExit(main())
