"""``python -m skillcell``: the command line."""

from skillcell.cli import main

raise SystemExit(main())
