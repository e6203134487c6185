"""The PyTorch reference's training step, timed on request (run by benchmarks/train_throughput.py --reference).

Runs with a Python that has torch (never a dependency of tmnet-jax) and a checkout of rosinality/vq-vae-2-pytorch:

    python benchmarks/reference_train.py --rosinality DIR --batch BATCH.npz --weights-out W.npz

It builds rosinality's `VQVAE` (their defaults: RGB, channel 128, 2 residual blocks of 32, 512 codes of 64, bottom
stride 4: the `rosinality` TextureVAE preset), fills it with the parity fixtures' seeded weights
(tests/parity_weights.py), writes that state dict to --weights-out (so the caller converts and runs the very same
weights), and loads the images of BATCH.npz (`images`, (N, H, W, C) in [-1, 1]). One training step is theirs
(train_vqvae.py): the model in training mode (EMA codebook updates), MSE reconstruction + 0.25 latent loss,
backward, Adam. After one warm-up step it prints `ready`, then answers each line `steps K` on standard input with
one JSON line {"times": [seconds of each of K steps]}; `quit` (or end of input) ends it. Answering on request lets
the caller interleave its own steps with these in one window of a noisy machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def build_vqvae(rosinality: Path, seed: int):
    """rosinality's VQVAE with their defaults, filled with the parity fixtures' weights -> (model, state dict)."""
    import torch

    sys.path.insert(0, str(rosinality))
    sys.path.insert(0, str(ROOT / "tests"))
    from parity_weights import reference_weights
    from vqvae import VQVAE

    model = VQVAE()
    shapes = [(k, tuple(v.shape)) for k, v in model.state_dict().items()]
    state = reference_weights(shapes, seed)
    model.load_state_dict({k: torch.from_numpy(v) for k, v in state.items()}, strict=False)
    return model, state


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rosinality", type=Path, required=True)
    parser.add_argument("--batch", type=Path, required=True, help=".npz with `images` (N, H, W, C) in [-1, 1]")
    parser.add_argument("--weights-out", type=Path, required=True, help="where to write the state dict (.npz)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the weights")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    model, state = build_vqvae(args.rosinality, args.seed)
    np.savez(args.weights_out, **state)
    with np.load(args.batch, allow_pickle=False) as data:
        images = torch.from_numpy(np.ascontiguousarray(data["images"].transpose(0, 3, 1, 2)))
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)

    def step() -> float:
        t0 = time.perf_counter()
        optimizer.zero_grad()
        out, latent_loss = model(images)
        loss = torch.nn.functional.mse_loss(out, images) + 0.25 * latent_loss.mean()
        loss.backward()
        optimizer.step()
        return time.perf_counter() - t0

    step()
    print(json.dumps({"ready": True, "torch": torch.__version__, "threads": torch.get_num_threads()}), flush=True)
    for line in sys.stdin:
        words = line.split()
        if not words or words[0] == "quit":
            break
        print(json.dumps({"times": [step() for _ in range(int(words[1]))]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
