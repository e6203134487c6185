"""Data: shape formats, built-in and procedural shapes, importers and loaders."""
