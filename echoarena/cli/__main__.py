from echoarena.cli import main

raise SystemExit(main())
