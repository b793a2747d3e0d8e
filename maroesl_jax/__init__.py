"""maroesl-jax: learn a Go2 locomotion skill from one video (MA-ROESL in pure JAX + MJX)."""

__version__ = "0.1.0"
