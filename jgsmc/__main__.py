from jgsmc.app.cli import main

raise SystemExit(main())
