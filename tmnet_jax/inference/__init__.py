"""The inference API: a trained run loaded for generation, texturing and interpolation.

    from tmnet_jax.inference import load_run
    from tmnet_jax.pipeline.results import write_textured

    run = load_run("demo_out/run")
    shapes = run.generate(4, seed=0)                       # [TexturedShape], in memory
    textured = run.texture("demo_out/raw/chair_00021", 2)  # textures for a given untextured shape
    steps = run.interpolate("ds/shapes/a", "ds/shapes/b", 5)
    write_textured("out/" + shapes[0].name, shapes[0])     # GLB, OBJ + MTL + PNGs, renders

Loading reads only the run folder (model parameters, normaliser, statistics,
the encoded maps' index), never the data set, and imports no training code
(nothing from `tmnet_jax.train`; optax only as far as `flax.nnx` itself imports
it): a machine that only generates needs the checkpoints alone. Every result
is a function of (run, seed, index, settings), so a second process reproduces
it exactly.
"""

from tmnet_jax.inference.interpolation import Interpolation
from tmnet_jax.inference.run import Run, load_run
from tmnet_jax.inference.shapes import BoxedInput, TexturedShape

__all__ = ["BoxedInput", "Interpolation", "Run", "TexturedShape", "load_run"]
