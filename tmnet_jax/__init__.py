"""tmnet-jax: TM-NET textured mesh generation in JAX/Flax.

Layers (lower never import higher): geometry -> data -> models -> train ->
sampling -> pipeline -> cli.
"""

__version__ = "0.1.0"

from tmnet_jax.errors import InvalidMeshError, ShapeError, TmnetError, UnknownCategoryError

__all__ = ["InvalidMeshError", "ShapeError", "TmnetError", "UnknownCategoryError", "__version__"]
