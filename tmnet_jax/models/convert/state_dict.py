"""Reading a PyTorch state dict and mapping it onto an NNX module (docs/reference.md#importing-checkpoints).

A converter lists, for every tensor of the reference network, its state-dict key, the NNX variable it
becomes and how (`Entry.how`, the layout change). `apply_entries` checks the whole state dict first:
every missing key, unexpected key and key of the wrong shape is reported in one `ConversionError`
(with the shape found and the shape the config implies), and nothing is set unless all of them fit.

Layouts: PyTorch convolutions are (out, in, kh, kw) and ours (kh, kw, in, out); transposed convolutions
(in, out, kh, kw), flipped spatially relative to ours; linear layers (out, in); weight norm is a pair
`weight_g` (out, 1, ...) and `weight_v` (or `parametrizations.weight.original0/1` in newer PyTorch);
EMA codebooks (dim, codes).
"""

from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.errors import TmnetError

M = TypeVar("M", bound=nnx.Module)

# Wrappers around a state dict in the files the reference code writes: the authors' agents save
# {"model_state_dict": ..., "optimizer_state_dict": ..., ...}, rosinality's PixelSNAIL script {"model": ...}.
_WRAPPERS = ("model_state_dict", "state_dict", "model")


class ConversionError(TmnetError, ValueError):
    """A state dict that does not fit the model its config describes (every offending key listed)."""


@dataclass(frozen=True)
class Entry:
    """One reference tensor: its state-dict key, the NNX variable it becomes (a path of attribute names and
    list indices ending in the variable's name) and the layout change `how`:

    - "same"; "conv" (OIHW -> HWIO); "conv_transpose" (IOHW, flipped -> HWIO); "linear" ((out, in) -> (in, out));
    - "wn_g" / "wn_g_linear" ((out, 1, 1, 1) / (out, 1) -> (out,)); "wn_v" (a weight-norm conv direction,
      OIHW -> HWIO); "wn_v_linear" ((out, in) -> (1, 1, in, out)); "codebook" ((dim, codes) -> (codes, dim));
    - "ignore": accepted, not used (training-only buffers, what we compute ourselves);
    - "zero" / "one" (key ""): a variable of ours the reference lacks, set to zeros / ones;
    - "conv_swap_in:N": "conv" with the first N input channels moved after the others (a concatenation in
      the other order).
    """

    key: str
    path: tuple[str | int, ...]
    how: str
    shape: tuple[int, ...] | None = None  # for "ignore": the shape expected
    optional: bool = False  # may be absent (a buffer the reference recomputes from its sizes)


# Layout changes that take no tensor: variables of ours the reference does not have, set to what makes them
# have no effect.
_CONSTANT = {"zero": 0.0, "one": 1.0}


def _to_ours(a: np.ndarray, how: str) -> np.ndarray:
    if how == "same":
        return a
    if how in ("conv", "wn_v"):
        return a.transpose(2, 3, 1, 0)
    if how.startswith("conv_swap_in:"):
        n = int(how.split(":")[1])
        return np.concatenate([a[:, n:], a[:, :n]], axis=1).transpose(2, 3, 1, 0)
    if how == "conv_transpose":
        return a[:, :, ::-1, ::-1].transpose(2, 3, 0, 1)
    if how == "linear":
        return a.T
    if how in ("wn_g", "wn_g_linear"):
        return a.reshape(a.shape[0])
    if how == "wn_v_linear":
        return a.T[None, None]
    if how == "codebook":
        return a.T
    raise ValueError(f"unknown layout change {how!r}")


def torch_shape(ours: tuple[int, ...], how: str) -> tuple[int, ...]:
    """The reference tensor's shape for one of ours under the layout change `how`."""
    if how in ("same", "ignore"):
        return tuple(ours)
    if how in ("conv", "wn_v") or how.startswith("conv_swap_in:"):
        kh, kw, i, o = ours
        return (o, i, kh, kw)
    if how == "conv_transpose":
        kh, kw, i, o = ours
        return (i, o, kh, kw)
    if how in ("linear", "codebook"):
        return tuple(reversed(ours))
    if how == "wn_g":
        return (ours[0], 1, 1, 1)
    if how == "wn_g_linear":
        return (ours[0], 1)
    if how == "wn_v_linear":
        return (ours[3], ours[2])
    raise ValueError(f"unknown layout change {how!r}")


def _variable(model: nnx.Module, path: tuple[str | int, ...]) -> nnx.Variable:
    obj: Any = model
    for p in path:
        obj = obj[p] if isinstance(p, int) else getattr(obj, p)
    return obj


def _expected_shape(model: nnx.Module, entry: Entry, state: dict[str, np.ndarray]) -> tuple[int, ...]:
    if entry.how == "ignore":
        return tuple(entry.shape) if entry.shape is not None else tuple(np.shape(state.get(entry.key, ())))
    return torch_shape(tuple(_variable(model, entry.path).shape), entry.how)


def apply_entries(model: M, entries: list[Entry], state: dict[str, np.ndarray], source: str) -> M:
    """Set the model's variables from the state dict; ConversionError (naming `source`) listing every missing,
    unexpected or mis-shaped key, before anything is set. Every variable of the model must be covered."""
    problems = []
    known = {e.key for e in entries if e.how not in _CONSTANT}
    for e in (e for e in entries if e.how not in _CONSTANT):
        want = _expected_shape(model, e, state)
        if e.key not in state:
            if not e.optional:
                problems.append(f"missing {e.key} {want}")
        elif tuple(np.shape(state[e.key])) != want:
            problems.append(f"{e.key}: file {tuple(np.shape(state[e.key]))}, config {want}")
        elif e.how != "ignore" and not np.issubdtype(np.asarray(state[e.key]).dtype, np.floating):
            problems.append(f"{e.key}: dtype {np.asarray(state[e.key]).dtype}, expected floating point")
    problems += [f"unexpected {k} {tuple(np.shape(state[k]))}" for k in sorted(set(state) - known)]
    if problems:
        raise ConversionError(f"{source}: {len(problems)} key(s) do not fit the config: " + "; ".join(problems))
    for e in entries:
        variable = None if e.how == "ignore" else _variable(model, e.path)
        if e.how in _CONSTANT:
            assert variable is not None  # constants are never "ignore" entries
            variable.set_value(jnp.full(variable.shape, _CONSTANT[e.how], jnp.float32))
        elif variable is not None:
            value = _to_ours(np.asarray(state[e.key], np.float32), e.how)
            variable.set_value(jnp.asarray(np.ascontiguousarray(value)))
    unset = [
        jax.tree_util.keystr(path)
        for path, leaf in jax.tree_util.tree_leaves_with_path(nnx.to_pure_dict(nnx.state(model)))
        if isinstance(leaf, jax.ShapeDtypeStruct)
    ]
    if unset:  # a converter that forgot a variable: a bug here, not in the file
        raise RuntimeError(f"conversion left {len(unset)} variable(s) unset: {', '.join(unset[:5])}")
    return model


def reference_shapes(model: nnx.Module, entries: list[Entry]) -> list[tuple[str, tuple[int, ...]]]:
    """(key, shape) of every tensor a reference state dict for `model` holds, in entry order: what a file must
    contain to convert onto this config (the tensors of "ignore" entries with a known shape included)."""
    out = []
    for e in entries:
        if e.how in _CONSTANT or (e.how == "ignore" and e.shape is None):
            continue
        out.append((e.key, _expected_shape(model, e, {})))
    return out


def normalise_keys(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Keys as the reference code names them: DataParallel's `module.` prefix dropped, newer PyTorch's weight
    norm (`parametrizations.weight.original0/1`) renamed to `weight_g` / `weight_v`."""
    out = {}
    for key, value in state.items():
        key = key[len("module.") :] if key.startswith("module.") else key
        key = key.replace("parametrizations.weight.original0", "weight_g")
        key = key.replace("parametrizations.weight.original1", "weight_v")
        out[key] = value
    return out


def read_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """A state dict {key: array} from an .npz of it (no pickle) or, when torch is importable, a .pt / .pth file
    loaded with `weights_only=True` (a wrapping dict under model_state_dict / state_dict / model is opened).
    ConversionError naming the file when it is missing, unreadable or holds no tensors."""
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"{path}: no such file")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                state = {k: data[k] for k in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise ConversionError(f"{path}: cannot read ({type(exc).__name__}: {exc})") from None
    elif path.suffix in (".pt", ".pth", ".ckpt"):
        state = _read_torch(path)
    else:
        raise ConversionError(f"{path}: expected an .npz of the state dict, or a .pt / .pth file (with torch)")
    if not state:
        raise ConversionError(f"{path}: holds no tensors")
    return normalise_keys(state)


def _read_torch(path: Path) -> dict[str, np.ndarray]:
    try:
        import torch
    except ImportError:
        raise ConversionError(
            f"{path}: reading .pth needs torch, which is not installed; export the state dict as .npz "
            "(docs/reference.md#exporting-a-state-dict)"
        ) from None
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError, RuntimeError, ... for refused or damaged files
        line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConversionError(
            f"{path}: not loadable with weights_only=True ({line}); export the state dict as .npz "
            "(docs/reference.md#exporting-a-state-dict)"
        ) from None
    for key in _WRAPPERS:
        if isinstance(obj, dict) and isinstance(obj.get(key), dict):
            obj = obj[key]
            break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ConversionError(f"{path}: not a state dict (a dict of tensors)")
    return {k: v.detach().cpu().numpy() for k, v in obj.items()}
