"""Strict test set-up: float64 everywhere (the library itself never flips the flag), fixed keys."""

import jax

jax.config.update("jax_enable_x64", True)
