from keys_rl.query.rank import main

raise SystemExit(main())
