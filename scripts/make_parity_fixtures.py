"""Write the reference-parity fixtures (tests/fixtures/parity/) from local checkouts of the reference code.

Run it with a Python that has torch (never a dependency of tmnet-jax) and einops, outside the project's
environment; the reference code is not part of this repository:

    git clone https://github.com/rosinality/vq-vae-2-pytorch /tmp/rosinality
    git clone https://github.com/IGLICT/TM-NET /tmp/tmnet
    python scripts/make_parity_fixtures.py --rosinality /tmp/rosinality --tmnet /tmp/tmnet

For every case it builds the reference network, fills it with seeded weights (`tests/parity_weights.py`;
codebooks are then moved onto the network's own encoder outputs so that quantisation is not degenerate),
runs it in eval mode on seeded inputs and writes `<case>.weights.npz` (the state dict, exactly what a
user exports from a checkpoint) and `<case>.io.npz` (inputs and outputs), and `cases.json` (constructor
arguments, torch version). The parity tests convert the state dicts and compare without torch.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from parity_weights import pixels_to_images, reference_weights  # noqa: E402

# Small widths, every layer type: causal and plain gated blocks, attention, out residual blocks, weight norm,
# the conditioning ResNet on a top map and the authors' quantised vector condition (with and without the
# BatchNorm MLP), both VQ-VAE-2 variants with their two levels.
_SMALL = dict(n_class=16, channel=16, kernel_size=5, n_block=2, n_res_block=2, dropout=0.1)
_COND = dict(n_cond_res_block=2, cond_res_channel=8, cond_res_kernel=3)
_AUTHORS_COND = dict(n_condition_dim=64, n_condition_class=16, n_condition_sub_dim=16)


def _prior(name: str, source: str, kind: str, batch: int = 2, **ctor) -> dict:
    return dict(name=name, source=source, kind=kind, ctor=ctor, batch=batch)


CASES = [
    _prior(
        "rosinality_pixelsnail_top",
        "rosinality",
        "pixelsnail-top",
        **_SMALL,
        shape=[8, 8],
        res_channel=8,
        attention=True,
        n_out_res_block=1,
    ),
    _prior(
        "rosinality_pixelsnail_bottom",
        "rosinality",
        "pixelsnail-bottom",
        **_SMALL,
        **_COND,
        shape=[8, 8],
        res_channel=16,
        attention=False,
    ),
    _prior(
        "tmnet_pixelsnail_top_seed",
        "tmnet-pytorch",
        "pixelsnail-top",
        **_SMALL,
        **_COND,
        **_AUTHORS_COND,
        shape=[24, 8],
        res_channel=8,
        attention=True,
    ),
    _prior(
        "tmnet_pixelsnail_top_others",
        "tmnet-pytorch",
        "pixelsnail-top",
        batch=3,
        **{
            **_SMALL,
            **_COND,
            **_AUTHORS_COND,
            "kernel_size": 3,
            "n_block": 1,
            "n_cond_res_block": 1,
            "n_condition_dim": 96,
        },
        shape=[24, 8],
        res_channel=8,
        attention=True,
    ),
    _prior(
        "tmnet_pixelsnail_bottom",
        "tmnet-pytorch",
        "pixelsnail-bottom",
        **{**_SMALL, **_COND, "dropout": 0.0},
        shape=[16, 8],
        res_channel=16,
        attention=False,
        n_out_res_block=1,
    ),
    dict(
        name="rosinality_vqvae",
        source="rosinality",
        kind="vqvae",
        ctor=dict(in_channel=3, channel=16, n_res_block=2, n_res_channel=8, embed_dim=8, n_embed=16),
        batch=2,
        size=32,
    ),
    dict(
        name="tmnet_vqvae",
        source="tmnet-pytorch",
        kind="vqvae",
        ctor=dict(in_channel=4, channel=32, n_res_block=2, n_res_channel=8, embed_dim=8, n_embed=16, stride=8),
        batch=2,
        size=64,
    ),
]


# The reference networks at the sizes of our presets, batch 1. Their state dicts (85 M values for rosinality's
# top prior) are not stored: the tests regenerate them from the key list and the seed, plus the codebooks the
# script moved (`overrides`); only summaries of the outputs are stored.
_ROS = dict(channel=256, kernel_size=5, n_block=4, n_res_block=4, res_channel=256, dropout=0.1)
_AUTHORS = dict(
    channel=256,
    kernel_size=5,
    n_block=4,
    n_res_block=4,
    n_cond_res_block=3,
    cond_res_channel=256,
    cond_res_kernel=3,
    n_out_res_block=0,
    n_class=256,
)
PRESET_CASES = [
    _prior("preset_rosinality_top", "rosinality", "pixelsnail-top", batch=1, shape=[32, 32], n_class=512, **_ROS),
    _prior(
        "preset_rosinality_bottom",
        "rosinality",
        "pixelsnail-bottom",
        batch=1,
        shape=[64, 64],
        n_class=512,
        attention=False,
        n_cond_res_block=3,
        cond_res_channel=256,
        **_ROS,
    ),
    _prior(
        "preset_tmnet_top_seed",
        "tmnet-pytorch",
        "pixelsnail-top",
        batch=1,
        shape=[96, 16],
        res_channel=128,
        attention=True,
        dropout=0.1,
        n_condition_dim=64,
        n_condition_class=256,
        n_condition_sub_dim=16,
        **_AUTHORS,
    ),
    _prior(
        "preset_tmnet_top_others",
        "tmnet-pytorch",
        "pixelsnail-top",
        batch=2,
        shape=[96, 16],
        res_channel=128,
        attention=True,
        dropout=0.1,
        n_condition_dim=6064,
        n_condition_class=256,
        n_condition_sub_dim=16,
        **_AUTHORS,
    ),
    _prior(
        "preset_tmnet_bottom",
        "tmnet-pytorch",
        "pixelsnail-bottom",
        batch=1,
        shape=[192, 32],
        res_channel=256,
        attention=False,
        dropout=0.0,
        **_AUTHORS,
    ),
    dict(
        name="preset_rosinality_vqvae",
        source="rosinality",
        kind="vqvae",
        batch=1,
        size=256,
        ctor=dict(in_channel=3, channel=128, n_res_block=2, n_res_channel=32, embed_dim=64, n_embed=512),
    ),
    dict(
        name="preset_tmnet_vqvae",
        source="tmnet-pytorch",
        kind="vqvae",
        batch=1,
        size=256,
        ctor=dict(in_channel=4, channel=128, n_res_block=2, n_res_channel=32, embed_dim=64, n_embed=256, stride=8),
    ),
]
# The authors' geometry VAEs on our chair template (2,168 vertices) at their sizes, state dicts regenerated.
GEOMETRY_CASES = [
    dict(name="tmnet_geovae", source="tmnet-pytorch", kind="geovae", batch=2, ctor=dict(geo_hidden_dim=64)),
    dict(name="tmnet_spvae", source="tmnet-pytorch", kind="spvae", batch=4, ctor=dict(geo_hidden_dim=64, part_num=8)),
]
SUMMARY_POSITIONS = 96  # full logit vectors kept per preset case; every position keeps max, logsumexp, argmax, margin


def summarise(io: dict, rng) -> dict:
    """A preset case's outputs, small enough to commit: per-position statistics of the logits (all positions)
    and the whole vectors at sampled positions; z_e and decodes at sampled positions."""
    out = {k: v for k, v in io.items() if k in ("codes", "cond", "cond_tokens", "cond_token_margins", "pixels")}
    if "logits" in io:
        logits = io["logits"].astype(np.float64)
        flat = logits.reshape(-1, logits.shape[-1])
        top2 = np.sort(flat, axis=1)[:, -2:]
        lse = top2[:, 1] + np.log(np.exp(flat - top2[:, 1:]).sum(1))
        pick = np.sort(rng.choice(len(flat), SUMMARY_POSITIONS, replace=False))
        shape = logits.shape[:-1]
        out |= {
            "logit_max": top2[:, 1].reshape(shape).astype(np.float32),
            "logit_logsumexp": lse.reshape(shape).astype(np.float32),
            "logit_argmax": flat.argmax(1).reshape(shape).astype(np.int32),
            "logit_margin": (top2[:, 1] - top2[:, 0]).reshape(shape).astype(np.float32),
            "logits_at": flat[pick].astype(np.float32),
            "logit_positions": pick.astype(np.int32),
        }
        return out
    out |= {k: io[k] for k in ("top", "bottom", "top_margins", "bottom_margins")}
    for key in ("z_e_top", "z_e_bottom", "decoded", "decoded_codes"):
        flat = io[key].reshape(-1, io[key].shape[-1])
        pick = np.sort(rng.choice(len(flat), min(len(flat), 4 * SUMMARY_POSITIONS), replace=False))
        out[f"{key}_at"], out[f"{key}_positions"] = flat[pick], pick.astype(np.int32)
        out[f"{key}_absmax"] = np.float32(np.abs(io[key]).max())
    return out


def import_reference(source: str, rosinality: Path, tmnet: Path):
    """(PixelSNAIL class(es), VQVAE class) of a reference checkout."""
    if source == "rosinality":
        sys.path.insert(0, str(rosinality))
        import pixelsnail
        import vqvae

        sys.path.pop(0)
        return {"top": pixelsnail.PixelSNAIL, "bottom": pixelsnail.PixelSNAIL, "vqvae": vqvae.VQVAE}
    import importlib
    import types

    # The package's __init__ imports every network (the geometry VAEs need torch_geometric): register the
    # package without running it, so only the modules asked for are imported.
    package = types.ModuleType("networks")
    package.__path__ = [str(tmnet / "python" / "networks")]
    sys.modules.setdefault("networks", package)
    networks_vqvae = importlib.import_module("networks.networks_vqvae")
    networks_pixelsnail = importlib.import_module("networks.networks_pixelsnail")
    return {
        "top": networks_pixelsnail.PixelSNAILTop,
        "bottom": networks_pixelsnail.PixelSNAIL,
        "vqvae": networks_vqvae.VQVAE,
    }


def fill(model, seed: int) -> dict[str, np.ndarray]:
    """Load seeded weights into `model`; returns the state dict as arrays."""
    import torch

    shapes = [(k, tuple(v.shape)) for k, v in model.state_dict().items()]
    weights = reference_weights(shapes, seed)
    missing, unexpected = model.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()}, strict=False)
    assert not unexpected and set(missing) <= {"background"}, (missing, unexpected)
    return weights


def margins(z: np.ndarray, embed: np.ndarray) -> np.ndarray:
    """Per vector of z (..., D): the gap between its second-nearest and nearest code (embed (D, K))."""
    flat = z.reshape(-1, z.shape[-1]).astype(np.float64)
    dist = (flat**2).sum(1, keepdims=True) - 2 * flat @ embed + (embed**2).sum(0, keepdims=True)
    two = np.sort(dist, axis=1)[:, :2]
    return (two[:, 1] - two[:, 0]).reshape(z.shape[:-1]).astype(np.float32)


def capture(module):
    """Register a hook keeping the (first) input and the output of `module`'s forward."""
    seen = {}

    def hook(_, args, output):
        seen["input"] = args[0].detach().clone()
        seen["output"] = output

    module.register_forward_hook(hook)
    return seen


def spread_codebook(quantize, z, rng):
    """Move a Quantize's codebook onto vectors of z (N, D) plus noise, so codes are all in use."""
    import torch

    pick = rng.choice(z.shape[0], quantize.embed.shape[1], replace=z.shape[0] < quantize.embed.shape[1])
    embed = z[pick] + rng.normal(0.0, 0.3 * z.std() + 1e-3, (len(pick), z.shape[1]))
    quantize.embed.data.copy_(torch.from_numpy(embed.T.astype(np.float32)))
    quantize.embed_avg.data.copy_(quantize.embed.data * quantize.cluster_size.data[None])


def run_pixelsnail(case, classes, rng, seed):
    import torch

    c = case["ctor"]
    top = case["kind"] == "pixelsnail-top"
    model = classes["top" if top else "bottom"](**c).eval()
    fill(model, seed)
    b, (h, w) = case["batch"], c["shape"]
    codes = rng.integers(0, c["n_class"], (b, h, w))
    io = {"codes": codes.astype(np.int32)}
    cond = None
    if top and case["source"] == "tmnet-pytorch":
        cond = rng.normal(0.0, 1.0, (b, 1, 1, c["n_condition_dim"])).astype(np.float32)
        io["cond"] = cond[:, 0, 0]
        seen = capture(model.quantize)
        with torch.no_grad():  # a first pass to put the condition codebook where the tokens are
            model(torch.from_numpy(codes), condition=torch.from_numpy(cond))
        tokens = seen["input"].reshape(-1, c["n_condition_sub_dim"]).numpy()
        spread_codebook(model.quantize, tokens, rng)
        cond = torch.from_numpy(cond)
    elif not top:
        top_map = rng.integers(0, c["n_class"], (b, h // 2, w // 2))
        io["cond"] = top_map.astype(np.int32)
        cond = torch.from_numpy(top_map)
    with torch.no_grad():
        out = model(torch.from_numpy(codes), condition=cond)
    io["logits"] = out[0].permute(0, 2, 3, 1).numpy()  # NHWC, as tmnet-jax
    if top and case["source"] == "tmnet-pytorch":
        tokens = seen["input"]
        io["cond_tokens"] = seen["output"][2].numpy().astype(np.int32)
        io["cond_token_margins"] = margins(tokens.numpy(), model.quantize.embed.numpy())
    return model, io


def chair_template():
    """(vertices (N, 3), faces (F, 3)) of our chair template box, from the project's NumPy geometry code
    (imported without the package's __init__, which needs the project's whole environment)."""
    import importlib
    import types

    for name, path in (("tmnet_jax", ROOT / "tmnet_jax"), ("tmnet_jax.geometry", ROOT / "tmnet_jax" / "geometry")):
        package = types.ModuleType(name)
        package.__path__ = [str(path)]
        sys.modules.setdefault(name, package)
    box = importlib.import_module("tmnet_jax.geometry.box").template_box("chair")
    return box.vertices, box.faces


def import_geometry(tmnet: Path, workdir: Path):
    """The authors' GeoVAE and SPVAE classes, run as with the PyTorch Geometric of their requirements (1.4):
    torch_scatter's scatter_add (a compiled package) is given by torch's index_add, and the graph
    convolutions propagate over dimension 0 (node_dim, 0 in PyG 1.4, -2 since)."""
    import importlib
    import types

    import torch

    def scatter_add(src, index, dim=0, dim_size=None):
        size = list(src.shape)
        size[dim] = int(index.max()) + 1 if dim_size is None else dim_size
        return src.new_zeros(size).index_add_(dim, index, src)

    sys.modules.setdefault("torch_scatter", types.SimpleNamespace(scatter_add=scatter_add))
    import_reference("tmnet-pytorch", workdir, tmnet)  # registers the `networks` package
    geovae = importlib.import_module("networks.networks_geovae")
    spvae = importlib.import_module("networks.networks_spvae")

    def build_geovae(**ctor):
        import scipy.io

        vertices, faces = chair_template()
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        edges = np.unique(np.concatenate([edges, edges[:, ::-1]]), axis=0)
        mat = workdir / "chair_template.mat"
        scipy.io.savemat(mat, {"V": vertices, "F": faces + 1, "edge_index": edges})
        model = geovae.GeoVAE(ref_mesh_mat=str(mat), **ctor)
        for module in model.modules():
            if hasattr(module, "node_dim"):
                module.node_dim = 0
        return model

    del torch
    return build_geovae, spvae.SPVAE


def run_geometry(case, build, rng, seed):
    """The authors' GeoVAE / SPVAE in eval mode on seeded inputs: posterior mean and log-variance, and the
    decoding of the mean."""
    import torch

    model = build(**case["ctor"]).eval()
    fill(model, seed)
    b = case["batch"]
    if case["kind"] == "geovae":
        levels = rng.integers(0, 256, (b, model.num_point, 9), dtype=np.uint8)  # features in [-0.95, 0.95]
        x = pixels_to_images(levels) * np.float32(0.95)
        io = {"feature_levels": levels}
    else:
        x = rng.uniform(-1.0, 1.0, (b, model.feat_len)).astype(np.float32)
        io = {"inputs": x}
    with torch.no_grad():
        if case["kind"] == "geovae":
            mu, logvar = model.encode(torch.from_numpy(x))
            decoded = model.decode(mu)
        else:
            mu, logvar = model.encoder(torch.from_numpy(x))
            decoded = model.decoder(mu)
    io |= {"mu": mu.numpy(), "logvar": logvar.numpy(), "decoded": decoded.numpy()}
    return model, io


def run_vqvae(case, classes, rng, seed):
    import torch

    c = case["ctor"]
    model = classes["vqvae"](**c).eval()
    fill(model, seed)
    b, size = case["batch"], case["size"]
    # 8-bit images (as texture patches are), stored as bytes: x = u / 127.5 - 1.
    pixels = rng.integers(0, 256, (b, size, size, c["in_channel"]), dtype=np.uint8)
    x = torch.from_numpy(pixels_to_images(pixels).transpose(0, 3, 1, 2).copy())
    seen_t, seen_b = capture(model.quantize_t), capture(model.quantize_b)
    with torch.no_grad():  # first pass: put the top codebook on the top encoder's outputs, then the bottom's
        model.encode(x)
        spread_codebook(model.quantize_t, seen_t["input"].reshape(-1, c["embed_dim"]).numpy(), rng)
        model.encode(x)
        spread_codebook(model.quantize_b, seen_b["input"].reshape(-1, c["embed_dim"]).numpy(), rng)
        quant_t, quant_b, _, id_t, id_b = model.encode(x)
        dec = model.decode(quant_t, quant_b)
        dec_code = model.decode_code(id_t, id_b)
    io = {
        "pixels": pixels,
        "z_e_top": seen_t["input"].numpy(),
        "z_e_bottom": seen_b["input"].numpy(),
        "top": id_t.numpy().astype(np.int32),
        "bottom": id_b.numpy().astype(np.int32),
        "top_margins": margins(seen_t["input"].numpy(), model.quantize_t.embed.numpy()),
        "bottom_margins": margins(seen_b["input"].numpy(), model.quantize_b.embed.numpy()),
        "decoded": dec.permute(0, 2, 3, 1).numpy(),
        "decoded_codes": dec_code.permute(0, 2, 3, 1).numpy(),
    }
    return model, io


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rosinality", type=Path, required=True, help="checkout of rosinality/vq-vae-2-pytorch")
    parser.add_argument("--tmnet", type=Path, required=True, help="checkout of IGLICT/TM-NET")
    parser.add_argument("--out", type=Path, default=ROOT / "tests" / "fixtures" / "parity")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-presets", dest="presets", action="store_false", help="only the small cases")
    args = parser.parse_args(argv)

    import torch

    torch.manual_seed(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"torch": torch.__version__, "seed": args.seed, "cases": {}}
    geovae, spvae = import_geometry(args.tmnet, args.out)
    for i, case in enumerate(CASES + (PRESET_CASES if args.presets else []) + GEOMETRY_CASES):
        preset = case not in CASES  # too large to store: regenerated from the seed
        rng = np.random.default_rng(args.seed + 1000 + i)
        if case in GEOMETRY_CASES:
            model, io = run_geometry(case, geovae if case["kind"] == "geovae" else spvae, rng, args.seed + i)
        else:
            classes = import_reference(case["source"], args.rosinality, args.tmnet)
            run = run_vqvae if case["kind"] == "vqvae" else run_pixelsnail
            model, io = run(case, classes, rng, args.seed + i)
        state = {k: v.numpy() for k, v in model.state_dict().items()}
        entry = {k: case[k] for k in ("source", "kind", "ctor")} | {"weights_seed": args.seed + i}
        entry["parameters"] = int(sum(p.numel() for p in model.parameters()))
        if preset:
            entry["keys"] = [[k, list(v.shape)] for k, v in state.items()]
            # Codebooks were moved onto the network's outputs; embed_avg is embed * cluster_size again.
            overrides = {k: v for k, v in state.items() if k.endswith(".embed")}
            if overrides:
                np.savez_compressed(args.out / f"{case['name']}.overrides.npz", **overrides)
            if case in PRESET_CASES:
                io = summarise(io, rng)
        else:
            np.savez_compressed(args.out / f"{case['name']}.weights.npz", **state)
        np.savez_compressed(args.out / f"{case['name']}.io.npz", **io)
        record["cases"][case["name"]] = entry
        print(f"{case['name']}: {len(state)} tensors, {entry['parameters']:,} parameters, outputs {', '.join(io)}")
    (args.out / "chair_template.mat").unlink()
    (args.out / "cases.json").write_text(json.dumps(record, indent=1) + "\n")
    total = sum(p.stat().st_size for p in args.out.iterdir())
    print(f"{args.out}: {total / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
