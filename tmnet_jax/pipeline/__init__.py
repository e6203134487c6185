"""Pipelines: the jobs behind the CLI (representation, demo; later generate, texture, evaluate)."""
