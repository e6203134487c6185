"""The paper's Table 2 protocol: a shape against its reference, by renders.

Both shapes are rendered from the same `views` viewpoints, `size` pixels square, under
the same lighting and the *reference's* unit-cube normalisation (so a result that is
too large or shifted loses, as it should). Two variants:

- alpha ("without colour", Table 2): every colour replaced by one grey, alpha kept, so
  only geometry and transparency holes count;
- colour: the textured renders.

SSIM is scikit-image's (per channel, averaged); LPIPS (with a model from
`tmnet_jax.models.lpips.load_lpips`) is computed on the colour renders.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from tmnet_jax.geometry.metrics import render_ssim
from tmnet_jax.geometry.render import RenderOptions, render_views, unit_cube_normalization
from tmnet_jax.geometry.textured import TexturedMesh, alpha_only

LIGHTING = "white background, camera-relative key + fill lights and ambient (tmnet_jax.geometry.render)"


@dataclass(frozen=True)
class RenderProtocol(RenderOptions):
    """The evaluation's renders: views around the shape (12 in the paper, 20 degrees elevation), pixels per side,
    under one lighting (LIGHTING)."""

    def record(self, **extra) -> dict[str, Any]:
        """What a report stores about the protocol."""
        return asdict(self) | {"lighting": LIGHTING, "normalisation": "the reference's unit cube"} | extra


PAPER_PROTOCOL = RenderProtocol()  # 12 views at 256 x 256


def render_lpips(model, a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> np.ndarray:
    """LPIPS distance (V,) between paired renders a[v], b[v] ((H, W, 3) uint8, H, W >= 16)."""
    to_unit = lambda images: np.stack(images).astype(np.float32) / 127.5 - 1.0  # noqa: E731
    return np.asarray(model(to_unit(a), to_unit(b)), np.float64).reshape(len(a))


def render_pair(reference: list[TexturedMesh], result: list[TexturedMesh], protocol: RenderProtocol, alpha: bool):
    """(reference renders, result renders), each a list of `protocol.views` (H, W, 3) uint8 images."""
    norm = unit_cube_normalization(np.concatenate([m.vertices for m in reference]))
    if alpha:
        reference, result = [alpha_only(m) for m in reference], [alpha_only(m) for m in result]
    kwargs = {"views": protocol.views, "size": protocol.size, "normalization": norm}
    return render_views(reference, **kwargs), render_views(result, **kwargs)


def compare_to_reference(
    reference: list[TexturedMesh], result: list[TexturedMesh], protocol: RenderProtocol = PAPER_PROTOCOL, lpips=None
) -> dict[str, Any]:
    """{"ssim_alpha", "ssim_color" (means over the views), "lpips" (None without a model), "view_ssim_alpha",
    "view_ssim_color", "view_lpips"} of a result shape against its reference shape (lists of part meshes)."""
    out: dict[str, Any] = {}
    for variant in ("alpha", "color"):
        a, b = render_pair(reference, result, protocol, alpha=variant == "alpha")
        ssims = [render_ssim(x, y) for x, y in zip(a, b)]
        out[f"ssim_{variant}"] = float(np.mean(ssims))
        out[f"view_ssim_{variant}"] = [round(s, 5) for s in ssims]
    out["lpips"] = None
    if lpips is not None:
        distances = render_lpips(lpips, a, b)
        out["lpips"] = float(distances.mean())
        out["view_lpips"] = [round(float(d), 5) for d in distances]
    return out


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over shapes of `compare_to_reference` rows: {"shapes", "ssim_alpha", "ssim_color", "lpips"}."""
    mean = lambda key: float(np.mean([r[key] for r in rows])) if rows else None  # noqa: E731
    lpips = [r["lpips"] for r in rows if r.get("lpips") is not None]
    return {
        "shapes": len(rows),
        "ssim_alpha": mean("ssim_alpha"),
        "ssim_color": mean("ssim_color"),
        "lpips": float(np.mean(lpips)) if lpips and len(lpips) == len(rows) else None,
    }
