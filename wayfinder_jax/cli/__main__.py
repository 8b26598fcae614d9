"""`python -m wayfinder_jax.cli`: the `wayfinder` command."""

import sys

from wayfinder_jax.cli import main

sys.exit(main())
