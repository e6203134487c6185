"""Pipelines: the jobs behind the CLI (represent, stages, generate, texture, interpolate, evaluate, demo) and
the result writer (`results`)."""
