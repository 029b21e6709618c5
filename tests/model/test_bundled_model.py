"""Regression test of the shipped models (elsd_core/weights/default.pt, sap.pt, tiny.pt,
fast.pt, thorough.pt) on
examples/: their stored configs, and lines that lie on the image's edges (measured against
OpenCV LSD)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from elsd_core.data.adaptation import lsd_coverage
from elsd_core.data.images import load_image
from elsd_core.inference.detector import Detector
from elsd_core.model.checkpoint import resolve_model
from elsd_core.peers.classical import make_baseline

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.png"))


@pytest.fixture(scope="module")
def detector():
    return Detector(device="cpu")


@pytest.fixture(scope="module")
def tiny():
    return Detector("tiny", device="cpu")


@pytest.fixture(scope="module")
def fast():
    return Detector("fast", device="cpu")


def test_bundled_model_config(detector, tiny):
    """The default model: the tri-point mbv2 network (M-LSD's detector, ELSD's descriptor
    branch) at input 512, its lines refined as the tiny model's are, shipped with the
    license of the weights it starts from."""
    c, r = detector.config, detector.config.decode.refine
    assert c.name == "mbv2" and c.detector_heads == "tripoints" and c.mlsd_maps and c.keep_aspect
    assert c.input_size == 512 and c.input_shape(640, 480) == (512, 384) and c.length_norm == 128
    assert c.decode.threshold == 0.05 and c.decode.centerness_power == 0 and c.decode.max_lines == 500
    assert r == tiny.config.decode.refine and r.enabled and r.nfa_log_p == 5.0
    assert detector.has_descriptors
    weights = resolve_model("default").parent
    assert "Apache License" in (weights / "LICENSE-mlsd").read_text()
    assert "M-LSD" in (weights / "NOTICE").read_text()


def test_sap_model_is_the_default_network_decoded_for_sap(detector):
    """``sap``: the default's weights, unrefined, with the test-time flip and 1000 lines
    (benchmarks/flip_decoding.py); the NOTICE covers it."""
    sap = Detector("sap", device="cpu")
    c = sap.config
    assert c.decode.flip and not c.decode.refine.enabled and c.decode.max_lines == 1000
    assert c.decode.flip_distance == 4.0 and c.decode.threshold == 0.05 and c.input_size == 512
    assert dataclasses.replace(c, decode=detector.config.decode) == detector.config
    for name, p in sap.net.state_dict().items():
        assert torch.equal(p, detector.net.state_dict()[name]), name
    assert "sap.pt" in (resolve_model("sap").parent / "NOTICE").read_text()
    img = load_image(EXAMPLES[0])
    assert len(sap.detect(img)["lines"]) > len(Detector("default", device="cpu", refine=False).detect(img)["lines"])


def test_tiny_model_config(tiny):
    """The tiny model (the default before 0.2.0): model v8's network at input 512 with
    the a-contrario test (also selected by its older name, ``accurate``)."""
    c, r = tiny.config, tiny.config.decode.refine
    assert c.name == "tiny" and c.keep_aspect and c.length_norm == 128
    assert c.input_size == 512 and c.input_shape(640, 480) == (512, 384)
    assert r.enabled and c.decode.centerness_power == 0 and r.radius_later == 1.5
    assert c.decode.threshold == 0.10 and r.min_score == 0.10 and r.passes == 4
    assert r.score_power == 1
    assert (r.nfa_log_p, r.nfa_align_deg, r.nfa_gradient) == (5.0, 11.25, 64.0)
    assert tiny.has_descriptors
    assert resolve_model("accurate") == resolve_model("tiny")


def test_fast_model_is_the_tiny_network_at_448_without_the_a_contrario_test(tiny, fast):
    """Model v8's decoding (the default model before 2026-12-17), at threshold 0.16 since
    0.3.0 (0.14 before: about 0.7x LSD's time instead of 0.78x)."""
    c, r = fast.config, fast.config.decode.refine
    assert c.input_size == 448 and c.input_shape(640, 480) == (448, 320) and c.keep_aspect
    assert r.enabled and r.passes == 4 and c.decode.threshold == 0.16
    assert r.score_power == 1 and r.min_score == 0.12 and r.nfa_log_p == 0
    tiny_weights = tiny.net.state_dict()
    for name, value in fast.net.state_dict().items():
        assert torch.equal(value, tiny_weights[name]), name


def test_thorough_model_is_the_tiny_model_with_six_passes_at_lower_thresholds(tiny):
    """The tiny model's network, input and a-contrario test, with 6 refinement passes
    instead of 4 and the network threshold and min score at 0.08."""
    thorough = Detector("thorough", device="cpu")
    c, r = thorough.config, thorough.config.decode.refine
    d = tiny.config
    assert c.input_size == d.input_size == 512 and c.keep_aspect
    assert r.passes == 6 and c.decode.threshold == 0.08 and r.min_score == 0.08
    assert (r.nfa_log_p, r.nfa_align_deg, r.nfa_gradient) == (5.0, 11.25, 64.0)
    other = {"passes", "min_score"}
    assert {k: v for k, v in vars(r).items() if k not in other} == {
        k: v for k, v in vars(d.decode.refine).items() if k not in other
    }
    tiny_weights = tiny.net.state_dict()
    for name, value in thorough.net.state_dict().items():
        assert torch.equal(value, tiny_weights[name]), name


@pytest.mark.parametrize("name", ["detector", "tiny", "fast"])
@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_bundled_model_finds_the_edges_of_the_examples(name, path, request):
    """The default model: 26-156 lines per example, 89-99 % of their length on LSD
    segments (within 2 px and 5 degrees), median length 31-136 px (measured at 0.2.0).
    The tiny model: 33-238 lines, 90-93 %, median length 30-115 px. The
    fast model (model v8's decoding): 36-158 lines, 76-93 %, median length 29-49 px (v7:
    34-162 lines, 76-85 %; v6: 34-159 lines, 76-87 %; v5: 53-303 lines, 79-89 %). A broken
    decoding (lengths off by the input-size ratio, a wrong aspect mapping, an untrained
    network) falls far below."""
    detector = request.getfixturevalue(name)
    image = load_image(path)
    out = detector.detect(image, descriptors=True)
    lines = out["lines"]
    assert 20 <= len(lines) <= 600
    h, w = image.shape[:2]
    assert lines[..., 0].max() <= w - 1 and lines[..., 1].max() <= h - 1
    lsd_lines, _ = make_baseline("lsd")(image)
    on_edges = lsd_coverage(lines, lsd_lines, 2.0, 5.0)
    assert on_edges.mean() > 0.7
    lengths = np.linalg.norm(lines[:, 1] - lines[:, 0], axis=-1)
    assert np.median(lengths) > 10  # not a cloud of dashes


def test_network_alone_puts_its_lines_on_edges():
    """Without refinement, 75 % of the default network's line length lies within 3 px of
    LSD segments on the examples (measured at 0.2.0; the tiny network 75 %, 78 % at v5);
    lengths decoded in the wrong unit (the map's side instead of length_norm) overshoot
    the edges and give 66 % for the tiny network."""
    det = Detector(device="cpu", refine=False)
    lsd = make_baseline("lsd")
    shares = []
    for path in EXAMPLES:
        image = load_image(path)
        shares.append(lsd_coverage(det.detect(image)["lines"], lsd(image)[0], 3.0, 5.0).mean())
    assert np.mean(shares) > 0.72
