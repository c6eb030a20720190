from cabletrack.cli import main

raise SystemExit(main())
