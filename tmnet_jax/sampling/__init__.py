"""Sampling from trained models: index maps from a PixelSNAIL prior (`prior.sample`, with the naive and the
cached samplers), generated geometry (`geometry`), whole textured shapes (`textures`) and the options every
draw takes (`options`, importable without jax)."""
