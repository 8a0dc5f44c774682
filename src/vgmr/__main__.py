from vgmr.cli import main

raise SystemExit(main())
