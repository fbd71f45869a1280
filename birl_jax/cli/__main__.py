"""``python -m birl_jax.cli``: the same as ``birl-jax``."""

import sys

from birl_jax.cli.main import main

sys.exit(main())
