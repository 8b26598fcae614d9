"""Floor 1, what every layer shares: constants (`config`), checked values, 95% intervals,
`.npz` headers, the user cache directory, progress bars, CPU devices and `jax.distributed`,
one writer per run directory. Imports nothing else of the package."""
