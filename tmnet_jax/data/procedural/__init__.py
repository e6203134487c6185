"""Procedural shapes: chairs and tables (`synth`), cars, planes, their materials and UV primitives, and the
built-in analytic shapes of the tests."""
