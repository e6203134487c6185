"""What every resumable job shares: its settings are recorded with what it wrote, and a resume with other
settings is refused with the differences named, instead of mixing outputs of two settings in one folder."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from tmnet_jax.errors import TmnetError


class ResumeMismatchError(TmnetError, ValueError):
    """A job resumed on a folder written with other settings."""


def fingerprint(settings: Any) -> str:
    """A short stable digest (16 hex digits of sha256) of JSON-ready settings."""
    canonical = json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def differences(old: Any, new: Any, ignore: frozenset[str] = frozenset(), path: str = "") -> list[str]:
    """`key: old -> new` for every leaf that differs between two nested dicts (keys named in `ignore`, at any
    depth, are left out)."""
    if isinstance(old, dict) and isinstance(new, dict):
        keys = sorted(set(old) | set(new))
        return [d for k in keys if k not in ignore for d in differences(old.get(k), new.get(k), ignore, f"{path}{k}.")]
    if old != new:
        return [f"{path.rstrip('.')}: {old!r} -> {new!r}"]
    return []


def check_same_settings(where: str, old: dict, new: dict, advice: str, ignore: frozenset[str] = frozenset()) -> None:
    """ResumeMismatchError naming `where`, the first differences and `advice` when `old` and `new` differ."""
    changed = differences(old, new, ignore)
    if changed:
        more = f" (and {len(changed) - 4} more)" if len(changed) > 4 else ""
        raise ResumeMismatchError(f"{where}: written with other settings ({'; '.join(changed[:4])}{more}); {advice}")
