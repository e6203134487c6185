"""Typed errors raised by tmnet-jax.

Every error carries one human-readable line that names the offending input
(a file path, a part name or a config key) and the problem. The CLI prints
that line without a traceback.
"""

from __future__ import annotations


class TmnetError(Exception):
    """Base class of every error tmnet-jax raises on bad input."""


class UnknownCategoryError(TmnetError, ValueError):
    """A category name that is not one of chair, table, car, plane."""

    def __init__(self, name: str, known: tuple[str, ...]):
        super().__init__(f"unknown category {name!r}; expected one of: {', '.join(known)}")
        self.name = name


class UnknownPartError(TmnetError, ValueError):
    """A part name that is not in the category's part list."""

    def __init__(self, part: str, category: str, known: tuple[str, ...]):
        super().__init__(f"unknown part {part!r} for category {category!r}; expected one of: {', '.join(known)}")
        self.part = part


class InvalidMeshError(TmnetError, ValueError):
    """A mesh that cannot be used: empty, non-finite, degenerate, unreadable."""

    def __init__(self, source: str, problem: str):
        super().__init__(f"{source}: {problem}")
        self.source = source
        self.problem = problem


class ShapeError(TmnetError, ValueError):
    """An array or argument of the wrong shape or value."""
