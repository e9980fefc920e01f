"""``python -m estim_cli``: the `estim` command."""

import sys

from estim_cli import main

sys.exit(main())
