"""rosinality's PixelSNAIL sampling loop on a state dict: the reference speed (run by benchmarks/reference_sampling.py).

Runs with a Python that has torch (never a dependency of tmnet-jax) and a checkout of rosinality/vq-vae-2-pytorch:

    python benchmarks/reference_loop.py --rosinality DIR --weights TOP.npz --batch 1 [--rows 32] [--threads 2]

It builds their `PixelSNAIL` with the sizes of their top prior (32 x 32, 512 codes, channel 256, 4 x 4 residual
blocks of 256, attention), loads the state dict, and times their `sample.sample_model` (which re-runs the network
on the rows generated so far for every position) on the first --rows rows; prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import types
from pathlib import Path

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rosinality", type=Path, required=True)
    parser.add_argument("--weights", type=Path, required=True, help=".npz of the state dict")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--rows", type=int, default=32, help="rows of the 32 x 32 map to sample (cost grows per row)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    # sample.py imports torchvision only to save images; the loop needs neither.
    sys.modules.setdefault("torchvision", types.ModuleType("torchvision"))
    sys.modules.setdefault("torchvision.utils", types.SimpleNamespace(save_image=None))
    sys.path.insert(0, str(args.rosinality))
    from pixelsnail import PixelSNAIL
    from sample import sample_model

    model = PixelSNAIL([32, 32], 512, 256, 5, 4, 4, 256, attention=True, dropout=0.1, n_out_res_block=0)
    with np.load(args.weights, allow_pickle=False) as data:
        state = {k: torch.from_numpy(data[k]) for k in data.files}
    model.load_state_dict(state, strict=False)
    model.eval()
    t0 = time.perf_counter()
    maps = sample_model(model, "cpu", args.batch, [args.rows, 32], 1.0)
    seconds = time.perf_counter() - t0
    tokens = args.batch * args.rows * 32
    print(
        json.dumps(
            {
                "torch": torch.__version__,
                "threads": torch.get_num_threads(),
                "batch": args.batch,
                "rows": args.rows,
                "seconds": seconds,
                "tokens_per_second": tokens / seconds,
                "maps_shape": list(maps.shape),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
