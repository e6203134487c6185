"""Metrics: JSON lines, TensorBoard event files readable without TensorFlow, resume truncation."""

import struct

import pytest

from tmnet_jax.runs.metrics import MetricsWriter, read_metrics


def _scalars(folder):
    """(tag, step, value) of every scalar in the TensorBoard event files of a folder."""
    from tensorboardX.proto import event_pb2

    out = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        pos = 0
        while pos < len(data):
            (length,) = struct.unpack("<Q", data[pos : pos + 8])
            record = data[pos + 12 : pos + 12 + length]  # skip the length and its CRC
            pos += 12 + length + 4  # and the data CRC
            event = event_pb2.Event.FromString(record)
            for value in event.summary.value:
                out.append((value.tag, event.step, value.simple_value))
    return out


def test_jsonl_and_tensorboard(tmp_path):
    with MetricsWriter(tmp_path / "texture_vae") as w:
        for step in (10, 20, 30):
            w.write(step, {"loss": 1.0 / step, "l1": 0.5})
    records = read_metrics(tmp_path / "texture_vae" / "metrics.jsonl")
    assert [r["step"] for r in records] == [10, 20, 30] and records[0]["loss"] == pytest.approx(0.1)
    scalars = _scalars(tmp_path / "texture_vae" / "tensorboard")
    assert ("loss", 20, pytest.approx(0.05)) in [(t, s, v) for t, s, v in scalars]
    assert {t for t, _, _ in scalars} == {"loss", "l1"}


def test_non_finite_values_and_missing_loss(tmp_path):
    with MetricsWriter(tmp_path, tensorboard=False) as w:
        w.write(1, {"loss": float("nan")})
        with pytest.raises(ValueError, match="loss"):
            w.write(2, {"l1": 1.0})
    assert read_metrics(tmp_path / "metrics.jsonl") == [{"step": 1, "loss": None}]


def test_resume_drops_records_after_the_checkpoint(tmp_path):
    with MetricsWriter(tmp_path, tensorboard=False) as w:
        for step in range(1, 8):
            w.write(step, {"loss": float(step)})
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 8, "lo')  # a line torn by kill -9
    with MetricsWriter(tmp_path, resume_step=5, tensorboard=False) as w:
        w.write(6, {"loss": 60.0})
    steps = [(r["step"], r["loss"]) for r in read_metrics(tmp_path / "metrics.jsonl")]
    assert steps == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 4.0), (5, 5.0), (6, 60.0)]
