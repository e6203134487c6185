"""Training: typed run configs (config.py); the data-parallel stack (mesh, steps, checkpoints, loops) follows."""
