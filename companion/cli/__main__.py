"""``python -m companion.cli ...``: the same command as the ``companion`` console script."""

from companion.cli import main

raise SystemExit(main())
