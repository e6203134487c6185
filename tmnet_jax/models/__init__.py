"""Flax NNX modules: PartVAE, SP-VAE, TextureVAE, PixelSNAIL, VGG16, and their pure boundary (`pure`)."""
