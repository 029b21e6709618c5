import pytest
import torch

from elsd_core.model.config import preset
from elsd_core.model.elsd import ELSD
from elsd_core.model.frozen import FrozenForward


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return ELSD(preset("tiny", input_size=64)).eval()


@pytest.mark.parametrize("descriptors", [False, True])
def test_frozen_forward_matches_eager(net, descriptors):
    frozen = FrozenForward(net)
    x = torch.rand(2, 3, 64, 64)
    with torch.inference_mode():
        frozen(x, descriptors=descriptors)  # the first call runs eagerly
        got, want = frozen(x, descriptors=descriptors), net(x, descriptors=descriptors)
    assert len(frozen._graphs) == 1  # the second one ran the graph
    assert got.keys() == want.keys()
    assert ("desc_map" in got) == descriptors
    for name in want:
        torch.testing.assert_close(got[name], want[name], rtol=1e-4, atol=1e-5)


def test_frozen_forward_traces_once_per_shape_from_its_second_use(net):
    frozen = FrozenForward(net)
    with torch.inference_mode():
        frozen(torch.rand(1, 3, 64, 64), descriptors=False)
        assert len(frozen._graphs) == 0  # a shape seen once is not worth tracing
        frozen(torch.rand(1, 3, 64, 64), descriptors=False)
        frozen(torch.rand(1, 3, 64, 64), descriptors=False)
        assert len(frozen._graphs) == 1
        out = frozen(torch.rand(3, 3, 96, 96), descriptors=False)  # new shape: eager first
        assert len(frozen._graphs) == 1 and out["mid_logits"].shape == (3, 1, 48, 48)
        frozen(torch.rand(3, 3, 96, 96), descriptors=False)
    assert len(frozen._graphs) == 2


def test_frozen_forward_needs_eval_mode():
    with pytest.raises(ValueError, match="eval"):
        FrozenForward(ELSD(preset("tiny", input_size=64)).train())


def test_frozen_forward_falls_back_to_eager_when_tracing_fails(net, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no TorchScript here")

    monkeypatch.setattr(torch.jit, "trace", broken)
    frozen = FrozenForward(net)
    x = torch.rand(1, 3, 64, 64)
    with pytest.warns(RuntimeWarning, match="eager"), torch.inference_mode():
        frozen(x, descriptors=False)
        got = frozen(x, descriptors=False)
    with torch.inference_mode():
        torch.testing.assert_close(got["mid_logits"], net(x, descriptors=False)["mid_logits"])


def test_frozen_forward_traces_the_regression_flag_apart():
    from elsd_core.model.fuse import fuse_for_inference

    torch.manual_seed(0)
    fused = fuse_for_inference(ELSD(preset("tiny", input_size=64)).eval())
    frozen = FrozenForward(fused)
    x = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        for _ in range(2):
            frozen(x, descriptors=False)
            got = frozen(x, descriptors=False, dense_regression=False)
        want = fused(x, descriptors=False, dense_regression=False)
    assert len(frozen._graphs) == 2
    assert got.keys() == want.keys() and "regression_features" in got and "offset" not in got
    for name in want:
        torch.testing.assert_close(got[name], want[name], rtol=1e-4, atol=1e-5)
