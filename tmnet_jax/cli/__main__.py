"""`python -m tmnet_jax.cli ...` is `tmnet ...`."""

import sys

from tmnet_jax.cli import main

sys.exit(main())
