from maroesl_jax.cli import console_main

if __name__ == "__main__":  # runs only as `python -m maroesl_jax`, never on import
    console_main()
