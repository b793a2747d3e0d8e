import sys

from maroesl_jax.cli import main

sys.exit(main())
