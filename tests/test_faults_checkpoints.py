"""Damaged checkpoints never wedge a run: real orbax checkpoints on disk, truncated and bit-flipped for real,
are detected (checksums, orbax errors), skipped with a one-line warning for the next older step, never
modified, and set aside to RUN/<stage>/damaged_checkpoints/ when training saves again."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from tmnet_jax.runs.checkpoints import CHECKSUMS, DAMAGED, CheckpointError, Checkpoints, verify_checksums

MESH = Mesh(np.array(jax.devices()), ("data",))  # the test session's 4 simulated CPU devices
SHARDED, REPLICATED = NamedSharding(MESH, P("data")), NamedSharding(MESH, P())


def _values(step: int) -> dict[str, np.ndarray]:
    """Random (incompressible) arrays of a step: w is 64 KiB, the largest array file of the step."""
    rng = np.random.default_rng(step)
    return {
        "w": rng.standard_normal((256, 64)).astype(np.float32),
        "b": rng.standard_normal(16).astype(np.float32),
        "e": rng.standard_normal(4).astype(np.float32),
        "mu": rng.standard_normal((8, 4)).astype(np.float32),
    }


def _items(step: int) -> tuple[dict, dict]:
    """(model, train) items laid out like the training loop's, sharded over the 4 devices."""
    v = _values(step)
    model = {
        "params": {"w": jax.device_put(v["w"], SHARDED), "b": jax.device_put(v["b"], REPLICATED)},
        "extra": {"e": jax.device_put(v["e"], REPLICATED)},
    }
    train = {
        "step": jax.device_put(jnp.int32(step), REPLICATED),
        "opt_state": {"mu": jax.device_put(v["mu"], SHARDED)},
        "rng": jax.device_put(jnp.uint32(step), REPLICATED),
    }
    return model, train


def _abstract(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), tree)


TARGETS = tuple(_abstract(t) for t in _items(0))


def _save(directory: Path, steps, keep: int = 3) -> None:
    checkpoints = Checkpoints(directory, keep=keep)
    for step in steps:
        checkpoints.save(*_items(step), {"position": step}, step)
    checkpoints.close()


def _restore(directory: Path, step: int | None = None, read_only: bool = False):
    checkpoints = Checkpoints(directory, read_only=read_only)
    try:
        return checkpoints.restore(*TARGETS, step=step)
    finally:
        checkpoints.close()


def _assert_values(model: dict, train: dict, step: int) -> None:
    v = _values(step)
    np.testing.assert_array_equal(np.asarray(model["params"]["w"]), v["w"])
    np.testing.assert_array_equal(np.asarray(model["params"]["b"]), v["b"])
    np.testing.assert_array_equal(np.asarray(model["extra"]["e"]), v["e"])
    np.testing.assert_array_equal(np.asarray(train["opt_state"]["mu"]), v["mu"])
    assert int(train["step"]) == step


def _largest_array_file(step_dir: Path, item: str = "model") -> Path:
    """The biggest file of an item: the tensorstore data file holding w."""
    files = [p for p in (step_dir / item).rglob("*") if p.is_file()]
    return max(files, key=lambda p: p.stat().st_size)


def _truncate(path: Path) -> None:
    with open(path, "r+b") as fh:
        fh.truncate(path.stat().st_size // 2)


def _flip_bit(path: Path) -> None:
    """Flip one bit in the middle of the file (inside w's raw float data)."""
    position = path.stat().st_size // 2
    with open(path, "r+b") as fh:
        fh.seek(position)
        byte = fh.read(1)[0]
        fh.seek(position)
        fh.write(bytes([byte ^ 0x08]))


def _contents(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _listing(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under `folder` with its size and mtime (ns)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        st = p.stat()
        out[p.relative_to(folder).as_posix()] = (st.st_size if p.is_file() else -1, st.st_mtime_ns)
    return out


def _one_line_damage_warning(record, folder: Path) -> str:
    message = str(record.message)
    assert "\n" not in message and message.startswith(f"{folder.resolve()}: damaged checkpoint (")
    return message


def test_checksums_written_after_each_save_and_go_with_keep(tmp_path):
    directory = tmp_path / "stage" / "checkpoints"
    checkpoints = Checkpoints(directory, keep=2)
    checkpoints.save(*_items(1), {"position": 1}, 1)
    checkpoints.save(*_items(2), {"position": 2}, 2)  # finishes step 1 and its checksums first
    assert (directory / "1" / CHECKSUMS).is_file()
    checkpoints.wait()
    assert (directory / "2" / CHECKSUMS).is_file()
    checkpoints.save(*_items(3), {"position": 3}, 3)
    checkpoints.save(*_items(4), {"position": 4}, 4)
    checkpoints.close()
    assert (directory / "4" / CHECKSUMS).is_file()  # close() finishes the last one
    # orbax deleted steps 1 and 2 with their checksums: nothing of them lingers
    assert sorted(p.name for p in directory.iterdir()) == ["3", "4"]
    assert all(verify_checksums(directory / s) is None for s in ("3", "4"))
    assert not (tmp_path / "stage" / DAMAGED).exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an intact checkpoint restores without a word
        _assert_values(*_restore(directory)[:2], 4)


def test_truncated_array_file_falls_back_to_the_previous_step(tmp_path):
    """(a) The newest step's largest array file cut in half: a warning names the folder, step 2's values come back."""
    directory = tmp_path / "checkpoints"
    _save(directory, [1, 2, 3])
    _truncate(_largest_array_file(directory / "3"))
    with pytest.warns(UserWarning, match="damaged checkpoint") as record:
        model, train, loader, step = _restore(directory)
    assert step == 2 and loader == {"position": 2}
    _assert_values(model, train, 2)
    assert len(record) == 1
    message = _one_line_damage_warning(record[0], directory / "3")
    assert "bytes" in message and "when saved" in message and message.endswith("trying step 2")


def test_flipped_bit_is_caught_by_the_checksum_not_restored_wrong(tmp_path):
    """(b) One bit flipped in the middle of the array data: the checksum catches it; step 1 is restored."""
    directory = tmp_path / "checkpoints"
    _save(directory, [1, 2])
    data = _largest_array_file(directory / "2")
    _flip_bit(data)
    with pytest.warns(UserWarning, match="does not match its checksum") as record:
        model, train, _, step = _restore(directory)
    assert step == 1
    _assert_values(model, train, 1)
    _one_line_damage_warning(record[0], directory / "2")
    # why exceptions are not enough: without its checksums orbax reads the flipped step without a word
    # (the float data is stored raw), and its numbers are wrong
    bare = tmp_path / "bare" / "checkpoints"
    bare.mkdir(parents=True)
    shutil.copytree(directory / "2", bare / "2")
    (bare / "2" / CHECKSUMS).unlink()
    try:
        model, _, _, step = _restore(bare)
    except CheckpointError:
        return  # orbax noticed by itself
    assert step == 2 and not np.array_equal(np.asarray(model["params"]["w"]), _values(2)["w"])


def test_all_steps_damaged_is_one_line_listing_them(tmp_path):
    """(c)"""
    directory = tmp_path / "checkpoints"
    _save(directory, [1, 2])
    _truncate(_largest_array_file(directory / "2"))
    _flip_bit(_largest_array_file(directory / "1", "train"))
    with pytest.warns(UserWarning, match="damaged checkpoint") as record:
        with pytest.raises(CheckpointError) as error:
            _restore(directory)
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"{directory.resolve()}: every checkpoint is damaged")
    assert "step 2: model/" in message and "step 1: train/" in message
    assert len(record) == 2
    assert str(record[0].message).endswith("trying step 1") and str(record[1].message).endswith("no older checkpoint")
    checkpoints = Checkpoints(directory)
    with pytest.warns(UserWarning, match="damaged checkpoint"):
        with pytest.raises(CheckpointError, match="every checkpoint is damaged"):
            checkpoints.restore(*TARGETS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # asked again: the same error, no second warning
        with pytest.raises(CheckpointError, match="every checkpoint is damaged"):
            checkpoints.restore(*TARGETS)
    assert checkpoints.latest_step() is None
    checkpoints.close()


def test_explicit_damaged_step_is_an_error_without_fallback(tmp_path):
    """(d)"""
    directory = tmp_path / "checkpoints"
    _save(directory, [1, 2])
    _truncate(_largest_array_file(directory / "2"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(CheckpointError) as error:
            _restore(directory, step=2)
        message = str(error.value)
        assert "\n" not in message and message.startswith(f"{(directory / '2').resolve()}: damaged checkpoint (")
        _assert_values(*_restore(directory, step=1)[:2], 1)  # an intact explicit step still restores
        with pytest.raises(CheckpointError, match="no checkpoint at step 7"):
            _restore(directory, step=7)


def test_restore_model_read_only_falls_back_and_writes_nothing(tmp_path):
    """(e) Inference (read_only, model item only) falls back too; the run folder is left exactly as it was."""
    stage = tmp_path / "texture_vae"
    directory = stage / "checkpoints"
    _save(directory, [1, 2, 3])
    _truncate(_largest_array_file(directory / "3"))
    _flip_bit(_largest_array_file(directory / "2"))
    before = _listing(tmp_path)
    checkpoints = Checkpoints(directory, read_only=True)
    with pytest.warns(UserWarning, match="damaged checkpoint") as record:
        params, extra, step = checkpoints.restore_model(TARGETS[0]["params"], TARGETS[0]["extra"])
    checkpoints.close()
    assert step == 1
    np.testing.assert_array_equal(np.asarray(params["w"]), _values(1)["w"])
    np.testing.assert_array_equal(np.asarray(extra["e"]), _values(1)["e"])
    assert [str(r.message).split(": damaged")[0] for r in record] == [str((directory / s).resolve()) for s in "32"]
    assert _listing(tmp_path) == before
    # damage outside the model item does not stop inference from using the newest model
    fresh = tmp_path / "other" / "checkpoints"
    _save(fresh, [1, 2])
    _truncate(_largest_array_file(fresh / "2", "train"))
    checkpoints = Checkpoints(fresh, read_only=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert checkpoints.restore_model(TARGETS[0]["params"], TARGETS[0]["extra"])[2] == 2
    checkpoints.close()


def test_saving_over_a_damaged_step_sets_it_aside(tmp_path):
    """(f) Resumed at 2 because 3 is damaged, training saves 3 again: the damaged folder moves to
    damaged_checkpoints/ byte for byte, the new step 3 restores, the loop's bookkeeping follows the restore."""
    stage = tmp_path / "texture_vae"
    directory = stage / "checkpoints"
    _save(directory, [1, 2, 3])
    _truncate(_largest_array_file(directory / "3"))
    damaged = _contents(directory / "3")
    checkpoints = Checkpoints(directory, keep=3)
    assert checkpoints.latest_step() == 3
    with pytest.warns(UserWarning, match="damaged checkpoint"):
        model, train, _, step = checkpoints.restore(*TARGETS)
    assert step == 2 and checkpoints.latest_step() == 2 and checkpoints.all_steps() == [1, 2]
    _assert_values(model, train, 2)
    assert _contents(directory / "3") == damaged  # restoring modifies nothing
    with pytest.warns(UserWarning, match="moved to") as record:
        checkpoints.save(*_items(30), {"position": 30}, 3)
    checkpoints.close()
    (moved,) = (stage / DAMAGED).iterdir()
    assert moved.name.startswith("3-") and moved.name.endswith("Z")
    message = str(record[0].message)
    assert message.startswith(f"{(directory / '3').resolve()}: damaged checkpoint (") and "when saved" in message
    assert message.endswith(f") moved to {moved}") and "\n" not in message
    assert _contents(moved) == damaged
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model, train, loader, step = _restore(directory)
    assert step == 3 and loader == {"position": 30}
    np.testing.assert_array_equal(np.asarray(model["params"]["w"]), _values(30)["w"])
    checkpoints = Checkpoints(directory)
    assert checkpoints.all_steps() == [1, 2, 3]
    checkpoints.close()


def test_damaged_steps_do_not_count_towards_keep(tmp_path):
    """A writable instance sets the damaged steps it found aside at its first save, whatever its step: orbax's
    `keep` then never deletes the intact step that was restored while keeping the damaged one."""
    stage = tmp_path / "texture_vae"
    directory = stage / "checkpoints"
    _save(directory, [2, 4], keep=2)
    _flip_bit(_largest_array_file(directory / "4"))
    checkpoints = Checkpoints(directory, keep=2)
    with pytest.warns(UserWarning, match="damaged checkpoint"):
        assert checkpoints.restore(*TARGETS)[3] == 2
    with pytest.warns(UserWarning, match="moved to"):
        checkpoints.save(*_items(3), {"position": 3}, 3)
    checkpoints.close()
    assert sorted(p.name for p in directory.iterdir()) == ["2", "3"]
    assert [p.name.split("-")[0] for p in (stage / DAMAGED).iterdir()] == ["4"]


def test_old_checkpoint_without_checksums_still_restores(tmp_path):
    """(g) Written before checksums: trusted when orbax reads it (an orbax error still falls back); a writable
    instance then records the checksums of the step it restored, a read-only one writes nothing."""
    directory = tmp_path / "checkpoints"
    _save(directory, [1, 2, 3])
    for step in "123":
        (directory / step / CHECKSUMS).unlink()
    before = _listing(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model, train, _, step = _restore(directory, read_only=True)
    assert step == 3 and _listing(tmp_path) == before
    _assert_values(model, train, 3)
    _truncate(_largest_array_file(directory / "3"))
    with pytest.warns(UserWarning, match="damaged checkpoint") as record:
        model, train, _, step = _restore(directory, read_only=True)
    assert step == 2
    _assert_values(model, train, 2)
    message = _one_line_damage_warning(record[0], directory / "3")
    assert "although" not in message and len(message) < 500 and message.endswith("trying step 2")
    with pytest.warns(UserWarning, match="damaged checkpoint"):
        assert _restore(directory)[3] == 2
    assert [(directory / s / CHECKSUMS).exists() for s in "123"] == [False, True, False]
    assert verify_checksums(directory / "2") is None


def test_unknown_file_in_a_step_folder_is_ignored(tmp_path):
    """A temporary left by a kill inside atomic_write_json, or any file added later, is not damage."""
    directory = tmp_path / "checkpoints"
    _save(directory, [1])
    (directory / "1" / f".{CHECKSUMS}.abc.tmp").write_text("{")
    (directory / "1" / "notes.txt").write_text("hello")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _restore(directory)[3] == 1


def _tmnet(*args, devices: int = 1):
    """`tmnet ARGS` in a new process with `devices` CPU devices."""
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
    return subprocess.run(
        [sys.executable, "-m", "tmnet_jax.cli", *map(str, args)], capture_output=True, text=True, env=env
    )


@pytest.mark.slow
def test_cli_train_resumes_past_a_damaged_checkpoint(tmp_path, prepared_tables, micro_config_file):
    """(h) `tmnet train texture-vae` with its newest checkpoint truncated: exit 0, one-line warnings, resumed from
    the older step, the damaged one set aside and the stage finished."""
    from micro_config import micro

    from tmnet_jax.train.mesh import data_mesh
    from tmnet_jax.train.texture_vae import train_texture_vae

    # the first run in this process (what the command below runs, without its start-up), checkpoints at 2 and 4
    train_texture_vae(
        micro("texture_train.checkpoint_every=2"), prepared_tables, tmp_path, mesh=data_mesh(1), progress=False
    )
    directory = tmp_path / "texture_vae" / "checkpoints"
    assert sorted(int(p.name) for p in directory.iterdir()) == [2, 4]
    _truncate(_largest_array_file(directory / "4"))
    damaged = _contents(directory / "4")
    flags = ["--set", "texture_train.checkpoint_every=2", "--no-eval", "--quiet", "--workdir", tmp_path]
    command = ["train", "texture-vae", "--config", micro_config_file, "--data", prepared_tables.root, *flags]
    again = _tmnet(*command)
    assert again.returncode == 0, again.stderr
    lines = again.stderr.strip().splitlines()  # nothing but the two warnings: no traceback, no orbax debris
    assert len(lines) == 2 and all(line.startswith("tmnet: warning:") for line in lines), again.stderr
    assert lines[0].startswith(f"tmnet: warning: {directory / '4'}: damaged checkpoint (")
    assert lines[0].endswith("; trying step 2")
    assert "moved to" in lines[1]
    assert "trained steps 2..4" in again.stdout
    (moved,) = (tmp_path / "texture_vae" / DAMAGED).iterdir()
    assert _contents(moved) == damaged
    assert verify_checksums(directory / "4") is None and (directory / "4" / CHECKSUMS).exists()
