"""`python -m regen ...`: the same as the `regen` command."""

from regen.cli import main

raise SystemExit(main())
