"""`python -m canest` is the `canest` command."""

from canest.cli import main

raise SystemExit(main())
