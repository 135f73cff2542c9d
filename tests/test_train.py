"""The training CLI on a synthetic dataset (random rows, no simulation): the default validation
size, its one-line error, and the progress bar instead of per-epoch lines.

Training on collected data (checkpoints, metrics, the README's collect-then-train pair) is in
``test_collect.py``, which shares one compiled collection.
"""

import numpy as np
import pytest

from mjxplan import cli
from mjxplan import dataset
from mjxplan import train

ROWS = 40


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A dataset directory of ``ROWS`` random rows, half of them successful, in two shards."""
    d = tmp_path_factory.mktemp("synthetic")
    rng = np.random.default_rng(0)
    halves = np.array_split(np.arange(ROWS), 2)
    for k, rows in enumerate(halves):
        n = len(rows)
        arrays = {name: rng.normal(size=(n,) + shape).astype(dtype) if dtype != np.bool_
                  else (rows % 2 == 0) for name, (shape, dtype) in dataset.FIELDS.items()}
        dataset.write_shard(dataset.shard_path(d, k), arrays)
    dataset.write_manifest(d, {"gait": "jump", "transitions": ROWS, "shards": len(halves),
                               "plans": {"height": 0.04}})
    return d


@pytest.fixture
def no_persistent_cache(monkeypatch):
    monkeypatch.setattr(cli, "enable_compilation_cache", lambda: None)


@pytest.mark.parametrize("rows,expect", [
    (1, 1), (11, 1), (3000, 273), (20_000, 1818), (143_000, 13_000), (10**6, 13_000)])
def test_default_validation_size(rows, expect):
    assert train.default_val_transitions(rows) == expect


def test_explicit_validation_size_that_does_not_fit_is_one_line(synthetic, capsys):
    assert train.main(["--data", str(synthetic), "--out", "unused",
                       "--val-transitions", str(ROWS)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: --val-transitions {ROWS} must be between 1 and {ROWS - 1}: the "
                   f"dataset has {ROWS} rows and training needs at least one"], err


def test_training_shows_a_progress_bar_not_epoch_lines(synthetic, tmp_path, capsys,
                                                       no_persistent_cache):
    epochs = 2
    assert train.main(["--data", str(synthetic), "--out", str(tmp_path / "run"),
                       "--epochs", str(epochs), "--batch-size", "8"]) == 0
    out, err = capsys.readouterr()
    n_val = train.default_val_transitions(ROWS)
    assert f"trained on {ROWS - n_val} transitions, validated on {n_val}" in out, out
    assert "epoch 1" not in out + err
    for kind in ("classifier", "predictor"):
        # The bar's last state: every epoch done, the latest losses in its postfix.
        assert f"train {kind}: 100%" in err, err
        assert f"{epochs}/{epochs}" in err
    assert "val acc=" in err and "train=" in err
    assert (tmp_path / "run" / "classifier").is_dir() and (tmp_path / "run" / "predictor").is_dir()


def test_calibration_bins_and_error():
    """Two bins hold the predictions: 0.15 (observed 1 of 4) and 0.85 (3 of 4)."""
    p = np.array([0.1, 0.2, 0.1, 0.2, 0.8, 0.9, 0.8, 0.9])
    y = np.array([1, 0, 0, 0, 1, 1, 1, 0], bool)
    c = train.calibration(y, p, bins=10)
    np.testing.assert_allclose(c["predicted"], [0.1, 0.2, 0.8, 0.9])
    np.testing.assert_allclose(c["observed"], [0.5, 0.0, 1.0, 0.5])
    assert c["count"] == [2, 2, 2, 2]
    np.testing.assert_allclose(c["ece"], (0.4 + 0.2 + 0.2 + 0.4) / 4)
    coarse = train.calibration(y, p, bins=2)
    np.testing.assert_allclose(coarse["observed"], [0.25, 0.75])
    np.testing.assert_allclose(coarse["ece"], 0.1)
    assert train.calibration(np.ones(3, bool), np.ones(3))["count"] == [3]    # p = 1: last bin
