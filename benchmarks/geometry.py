"""Geometry front-end timings on a 2168-vertex (chair) box; prints JSON.

    python benchmarks/geometry.py [--repeats 5]

Times are medians over repeats (wall clock, this machine is shared and noisy).
Targets on the 2-core reference machine: registration <= 3 s, features <= 0.5 s,
reconstruction <= 20 ms. Not a test: it reports, it does not assert.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np

from tmnet_jax.data.procedural.builtin import slatted_armchair
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.acap import acap_features, reconstruct_vertices
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.metrics import chamfer_distance
from tmnet_jax.geometry.registration import RegistrationConfig, register_to_mesh

TARGETS_S = {"registration": 3.0, "features": 0.5, "reconstruction": 0.020}


def _median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    box = template_box("chair")
    targets = {
        "tapered_bent_box": P.tapered_bent_box(),
        "cylinder": P.cylinder(),
        "thick_ring": P.thick_ring(),
        "slatted_back": slatted_armchair()[1]["back"],
    }
    per_target = {}
    for name, mesh in targets.items():
        for label, cfg in (("default", RegistrationConfig()), ("authors_energy", RegistrationConfig(w_coverage=0.0))):
            seconds, result = _median_time(lambda mesh=mesh, cfg=cfg: register_to_mesh(mesh, box, cfg), args.repeats)
            v = result.vertices
            c = chamfer_distance(v, box.faces, mesh.vertices, mesh.faces).relative(mesh.diagonal)
            diag = np.linalg.norm(v.max(0) - v.min(0))
            err = np.linalg.norm(reconstruct_vertices(acap_features(v), center=v.mean(0)) - v, axis=1).mean() / diag
            per_target[f"{name}/{label}"] = {
                "registration_s": round(seconds, 4),
                "chamfer": round(c.symmetric, 6),
                "roundtrip_error": round(float(err), 7),
                "cg_iterations": int(sum(result.cg_iterations)),
            }
    v = register_to_mesh(targets["tapered_bent_box"], box).vertices
    feat_s, feats = _median_time(lambda: acap_features(v), max(20, args.repeats))
    rec_s, _ = _median_time(lambda: reconstruct_vertices(feats), max(50, args.repeats))
    rec0_s, _ = _median_time(lambda: reconstruct_vertices(feats, refine=0), max(50, args.repeats))
    registration_s = statistics.median(r["registration_s"] for k, r in per_target.items() if k.endswith("/default"))
    measured = {"registration": registration_s, "features": feat_s, "reconstruction": rec_s}
    report = {
        "benchmark": "geometry",
        "vertices": int(box.num_vertices),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "repeats": args.repeats,
        "seconds": {k: round(v, 5) for k, v in measured.items()},
        "reconstruction_no_refine_s": round(rec0_s, 5),
        "targets_s": TARGETS_S,
        "within_target": {k: measured[k] <= TARGETS_S[k] for k in TARGETS_S},
        "per_target": per_target,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
