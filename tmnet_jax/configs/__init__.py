"""The run configs that ship with tmnet-jax; `--config NAME` loads `NAME.py` from here.

tiny: procedural chairs at l = 64 with small networks (the demo's config);
chair, table, car, plane: the paper's sizes per category.
"""
