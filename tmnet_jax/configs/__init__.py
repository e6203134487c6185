"""The run configs that ship with tmnet-jax; `--config NAME` loads `NAME.py` from here.

tiny: procedural chairs at l = 64 with small networks (the demo's config);
tiny_table, tiny_car, tiny_plane: the same for the other categories (cars with RGB textures);
chair, table, car, plane: the paper's sizes per category.
"""
