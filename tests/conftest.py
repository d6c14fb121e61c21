import jax

# Tight comparisons need float64; the library itself never flips this flag.
jax.config.update("jax_enable_x64", True)
