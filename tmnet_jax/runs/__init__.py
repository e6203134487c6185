"""Run folders: their layout, configs, checkpoints, encoded maps, and each stage's model restored.

The one owner of what a run folder (RUN) holds, shared by training (which
writes through it) and inference (which reads through it). Depends on the
models, the configs and orbax, never on `tmnet_jax.train`:

- `config`: the typed run configs (RunConfig) and their files;
- `layout`: paths and small files of RUN (stage folders, groups, normaliser, latents);
- `checkpoints`: the orbax checkpoints of a stage;
- `encoded`: the encoded index maps (RUN/encoded) and their index;
- `sources`: map-style sources over the encoded maps (the priors' data);
- `restore`: each stage's model builder and its restore for inference.
"""
