import sys

from maroesl_jax.cli import main

if __name__ == "__main__":  # runs only as `python -m maroesl_jax`, never on import
    sys.exit(main())
