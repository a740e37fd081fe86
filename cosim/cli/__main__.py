"""`python -m cosim.cli`: the command line."""

from cosim.cli import main

raise SystemExit(main())
