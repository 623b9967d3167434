"""``python -m keys_rl.report SWEEP_DIR``: see :func:`keys_rl.report.main`."""

from keys_rl.report import main

raise SystemExit(main())
