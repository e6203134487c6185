"""The PyTorch reference's training step, timed on request (run by benchmarks/train_throughput.py --reference).

Runs with a Python that has torch, einops and scipy (never dependencies of tmnet-jax) and checkouts of
rosinality/vq-vae-2-pytorch and IGLICT/TM-NET:

    python benchmarks/reference_train.py --kind KIND --rosinality DIR --tmnet DIR --batch BATCH.npz --weights-out W.npz

KIND is the network, built as the parity fixtures build it (scripts/make_parity_fixtures.py):
- `vqvae`: rosinality's VQVAE with their defaults (the `rosinality` TextureVAE preset); BATCH `images`
  (N, H, W, C) in [-1, 1]. Their step (train_vqvae.py): training mode (EMA codebook updates), MSE + 0.25 latent loss.
- `pixelsnail-top` / `pixelsnail-bottom`: rosinality's PixelSNAIL at their train_pixelsnail.py sizes (the
  `rosinality-top` / `-bottom` presets); BATCH `codes` (B, H, W) and, for the bottom, `cond` (the top map).
  Their step: training mode (dropout 0.1), cross-entropy.
- `geovae`: the authors' GeoVAE (hidden 64) on the project's chair template; BATCH `features` (B, N, 9). Their step
  (agent_geovae.py): MSE x 9N + 0.001 KL per part.
- `spvae`: the authors' SPVAE (8 parts, part latents of 64, BatchNorm in training mode); BATCH `inputs`
  (B, 8 x 89). Their step (agent_spvae.py): summed squared error + 0.001 KL, per shape.
Every step ends with backward and Adam (lr 3e-4).

The network is filled with the parity fixtures' seeded weights (tests/parity_weights.py) and that state dict is
written to --weights-out, so the caller converts and runs the very same weights. After one warm-up step it prints
one JSON line (`ready`, torch version, threads, parameters), then answers each line `steps K` on standard input
with one JSON line {"times": [seconds of each of K steps]}; `quit` (or end of input) ends it. Answering on request
lets the caller interleave its own steps with these in one window of a noisy machine.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("vqvae", "pixelsnail-top", "pixelsnail-bottom", "geovae", "spvae")


def _parity_script():
    """scripts/make_parity_fixtures.py as a module: it owns how the reference networks are imported and built."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import make_parity_fixtures

    return make_parity_fixtures


def _case(cases: list[dict], name: str) -> dict:
    return next(case for case in cases if case["name"] == name)


def build(kind: str, rosinality: Path, tmnet: Path, seed: int):
    """(reference network filled with seeded weights, its state dict as arrays)."""
    parity = _parity_script()
    if kind in ("geovae", "spvae"):
        workdir = Path(tempfile.mkdtemp(prefix="tmnet-reference-"))
        geovae, spvae = parity.import_geometry(tmnet, workdir)
        case = _case(parity.GEOMETRY_CASES, f"tmnet_{kind}")
        model = (geovae if kind == "geovae" else spvae)(**case["ctor"])
    else:
        classes = parity.import_reference("rosinality", rosinality, tmnet)
        if kind == "vqvae":
            model = classes["vqvae"]()  # their defaults
        else:
            case = _case(parity.PRESET_CASES, f"preset_rosinality_{kind.split('-')[1]}")
            model = classes["top"](**case["ctor"])
    return model, parity.fill(model, seed)


def training_step(kind: str, model, batch: dict[str, np.ndarray]):
    """() -> seconds of one training step of `model` on the batch (zero_grad, forward, loss, backward, Adam)."""
    import torch
    import torch.nn.functional as F

    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)
    if kind == "vqvae":
        images = torch.from_numpy(np.ascontiguousarray(batch["images"].transpose(0, 3, 1, 2)))

        def loss_fn():
            out, latent_loss = model(images)
            return F.mse_loss(out, images) + 0.25 * latent_loss.mean()

    elif kind.startswith("pixelsnail"):
        codes = torch.from_numpy(batch["codes"].astype(np.int64))
        cond = torch.from_numpy(batch["cond"].astype(np.int64)) if "cond" in batch else None

        def loss_fn():
            out, _ = model(codes, condition=cond)
            return F.cross_entropy(out, codes)

    elif kind == "geovae":
        features = torch.from_numpy(batch["features"])
        n = features.shape[1]

        def loss_fn():
            _, out, mu, logvar = model(features)
            kl = -0.5 * torch.sum(1 + logvar - mu.pow(2) - logvar.exp()) / out.shape[0]
            return F.mse_loss(features, out) * n * 9 + 0.001 * kl

    else:
        inputs = torch.from_numpy(batch["inputs"])

        def loss_fn():
            _, out, mu, logvar = model(inputs)
            kl = -0.5 * torch.sum(1 + logvar - mu.pow(2) - logvar.exp()) / out.shape[0]
            return F.mse_loss(inputs, out, reduction="sum") / out.shape[0] + 0.001 * kl

    def step() -> float:
        t0 = time.perf_counter()
        optimizer.zero_grad()
        loss_fn().backward()
        optimizer.step()
        return time.perf_counter() - t0

    return step


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kind", choices=KINDS, required=True)
    parser.add_argument("--rosinality", type=Path, help="checkout of rosinality/vq-vae-2-pytorch")
    parser.add_argument("--tmnet", type=Path, help="checkout of IGLICT/TM-NET")
    parser.add_argument("--batch", type=Path, required=True, help="the batch (.npz), as the kind describes")
    parser.add_argument("--weights-out", type=Path, required=True, help="where to write the state dict (.npz)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the weights")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    needs = "tmnet" if args.kind in ("geovae", "spvae") else "rosinality"
    if getattr(args, needs) is None:
        parser.error(f"--kind {args.kind} needs --{needs}")

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    with contextlib.redirect_stdout(sys.stderr):  # the authors' constructors print; stdout carries the answers
        model, state = build(args.kind, args.rosinality, args.tmnet, args.seed)
    np.savez(args.weights_out, **state)
    with np.load(args.batch, allow_pickle=False) as data:
        batch = {k: data[k] for k in data.files}
    step = training_step(args.kind, model, batch)
    step()
    info = {"ready": True, "torch": torch.__version__, "threads": torch.get_num_threads()}
    info["parameters"] = int(sum(p.numel() for p in model.parameters()))
    print(json.dumps(info), flush=True)
    for line in sys.stdin:
        words = line.split()
        if not words or words[0] == "quit":
            break
        print(json.dumps({"times": [step() for _ in range(int(words[1]))]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
