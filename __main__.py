"""``python -m smcilc``: the command line, as the ``smcilc`` console script."""

from smcilc.cosim.cli import main

raise SystemExit(main())
