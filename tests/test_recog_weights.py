"""Weights files: round trip, and files that are not ours raise InputError without running code."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from liswarm.errors import InputError
from liswarm.recognition.classifier import Classifier
from liswarm.recognition.model import DESCRIPTOR_NAMES, PointNetClassifier
from liswarm.recognition.samples import pad_point_sets
from liswarm.recognition.weights_io import SHIPPED, save_weights

META = {"classes": ["drone", "bird"], "widths": [16, 32], "hidden": 16, "descriptor_count": len(DESCRIPTOR_NAMES)}


def _small(tmp_path, seed=0):
    torch.manual_seed(seed)
    model = PointNetClassifier(widths=(16, 32), hidden=16).eval()
    return save_weights(tmp_path / "w.safetensors", model.state_dict(), META), model


def _samples(rng, count=6):
    sets = [np.c_[rng.normal(0, 0.2, (k, 3)) + [80, 0, 10], rng.uniform(0, 255, k)] for k in rng.integers(1, 90, count)]
    return pad_point_sets(sets, 64)


def test_round_trip_gives_the_same_logits(tmp_path, rng):
    path, model = _small(tmp_path)
    clf = Classifier.load(path)
    s = _samples(rng)
    want = clf.logits(s)
    again = Classifier.load(path).logits(s)
    torch.testing.assert_close(want, again)
    for name, t in model.state_dict().items():
        torch.testing.assert_close(clf.model.state_dict()[name], t)


class _Boom:
    """A pickle payload that would create a file if it were ever unpickled."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_pickle_is_refused_and_never_run(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.safetensors"
    path.write_bytes(pickle.dumps({"w": _Boom(marker)}))
    (tmp_path / "evil.json").write_text(json.dumps(dict(META, format="liswarm-pointnet", version=1)))
    with pytest.raises(InputError, match="not a safetensors"):
        Classifier.load(path)
    assert not marker.exists()
    # a torch.save zip archive (pickle inside) as well
    torch.save({"w": torch.zeros(3)}, path)
    with pytest.raises(InputError, match="not a safetensors"):
        Classifier.load(path)


def test_garbage_and_missing_files(tmp_path):
    path = tmp_path / "g.safetensors"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(InputError, match="g.safetensors"):
        Classifier.load(path)
    path.write_bytes(b"")
    with pytest.raises(InputError):
        Classifier.load(path)
    with pytest.raises(InputError, match="not found"):
        Classifier.load(tmp_path / "none.safetensors")


def test_foreign_safetensors_files(tmp_path):
    path, model = _small(tmp_path)
    # someone else's tensors: no liswarm format tag
    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(other))
    with pytest.raises(InputError, match="not a liswarm weights file"):
        Classifier.load(other)
    # our tag, wrong keys
    state = {k: v for k, v in model.state_dict().items() if not k.startswith("head.0")}
    bad = save_weights(tmp_path / "keys.safetensors", state, META)
    with pytest.raises(InputError, match="do not fit"):
        Classifier.load(bad)
    # our tag, wrong shapes
    state = dict(model.state_dict())
    state["shared.0.weight"] = torch.zeros(16, 5, 1)
    bad = save_weights(tmp_path / "shape.safetensors", state, META)
    with pytest.raises(InputError, match="do not fit"):
        Classifier.load(bad)
    # meta missing or broken
    (tmp_path / "w.json").unlink()
    with pytest.raises(InputError, match="meta file"):
        Classifier.load(path)
    (tmp_path / "w.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        Classifier.load(path)
    (tmp_path / "w.json").write_text(
        json.dumps(dict(META, format="liswarm-pointnet", version=1, classes=["cat", "dog"]))
    )
    with pytest.raises(InputError, match="classes"):
        Classifier.load(path)


def test_shipped_weights_load_and_are_small():
    assert SHIPPED.is_file() and SHIPPED.with_suffix(".json").is_file()
    assert SHIPPED.stat().st_size < 4_000_000
    clf = Classifier.load()
    assert clf.meta["classes"] == ["drone", "bird"]


def test_weights_written_without_the_safetensors_package_load(tmp_path, rng):
    from liswarm.recognition.weights_io import FORMAT, VERSION, _write_safetensors

    path, model = _small(tmp_path)
    other = tmp_path / "plain.safetensors"
    _write_safetensors(other, model.state_dict(), {"format": FORMAT, "version": str(VERSION)})
    (tmp_path / "plain.json").write_text((tmp_path / "w.json").read_text())
    s = _samples(rng)
    torch.testing.assert_close(Classifier.load(other).logits(s), Classifier.load(path).logits(s))


def test_older_meta_without_descriptor_names(tmp_path, rng):
    from liswarm.recognition.model import LEGACY_DESCRIPTOR_NAMES

    torch.manual_seed(0)
    model = PointNetClassifier(widths=(16, 32), hidden=16, descriptor_count=len(LEGACY_DESCRIPTOR_NAMES)).eval()
    meta = dict(META, descriptor_count=len(LEGACY_DESCRIPTOR_NAMES))
    clf = Classifier.load(save_weights(tmp_path / "old.safetensors", model.state_dict(), meta))
    assert clf.descriptor_names == LEGACY_DESCRIPTOR_NAMES
    assert clf.logits(_samples(rng)).shape == (6, 2)
    bad = save_weights(tmp_path / "names.safetensors", model.state_dict(), dict(meta, descriptor_names=["colour"]))
    with pytest.raises(InputError, match="colour"):
        Classifier.load(bad)


def test_shared_layers_run_as_the_conv1d_they_store(rng):
    # the shared layers run as matrix products over [C·n] rows: the same as the Conv1d stack
    torch.manual_seed(0)
    model = PointNetClassifier(widths=(16, 32), hidden=16, mean_pool=True).eval()
    x = torch.randn(5, 4, 64)
    torch.testing.assert_close(model._shared_points(x), model.shared(x).transpose(1, 2), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("mean_pool", [False, True])
def test_folded_network_gives_the_module_logits(rng, mean_pool):
    # the classifier runs a batch-norm-folded copy; it must agree with the trained module in eval
    # mode, on clusters with padding rows, with none valid, and with every row valid
    from liswarm.recognition.model import FoldedPointNet

    torch.manual_seed(1)
    model = PointNetClassifier(widths=(16, 32, 24), hidden=16, descriptor_count=5, mean_pool=mean_pool)
    for m in model.modules():  # non-trivial running statistics, as after training
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-1, 1)
            m.running_var.uniform_(0.5, 2)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.5, 0.5)
    model.eval()
    x, d = torch.randn(7, 4, 64), torch.randn(7, 5)
    mask = torch.arange(64)[None, :] < torch.tensor([64, 1, 10, 0, 33, 64, 2])[:, None]
    folded = FoldedPointNet(model)
    with torch.no_grad():
        torch.testing.assert_close(folded(x, mask, d), model(x, mask, d), rtol=1e-4, atol=1e-4)
        full = torch.ones_like(mask)
        torch.testing.assert_close(folded(x, full, d, all_valid=True), model(x, full, d), rtol=1e-4, atol=1e-4)
