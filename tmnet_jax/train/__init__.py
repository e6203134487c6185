"""Training: the data-parallel stack (mesh, steps, state, optimizer, metrics, the shared loop) and one
module per stage. Writes run folders through `tmnet_jax.runs`; inference never imports this package."""
