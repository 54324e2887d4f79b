"""all-MiniLM-L6-v2 as packaged: offline, unit vectors, paraphrases near, and a clear error
without the package."""

from __future__ import annotations

import importlib.util

import pytest
import torch

from voxafford_core.modeling import sentence_encoder as se


def test_it_embeds_requests_as_unit_vectors_with_paraphrases_nearest():
    enc = se.sentence_encoder()
    assert se.sentence_encoder() is enc  # one per process
    texts = [
        "Grab the mug by its handle.",
        "Grasp the mug by its handle.",
        "Slice the bread with the knife.",
        "Cut the bread with the knife.",
    ]
    x = enc(texts)
    assert x.shape == (4, se.SENTENCE_DIM) and x.dtype == torch.float32
    torch.testing.assert_close(x.norm(dim=1), torch.ones(4))
    sim = x @ x.T
    # Each request is nearer its paraphrase than either request of the other pair.
    assert sim[0, 1] > sim[0, 2:].max() and sim[2, 3] > sim[2, :2].max()
    # A request asked again is served from the cache, the same vector; a batch of one agrees
    # with the batch it was first embedded in.
    torch.testing.assert_close(enc(texts[1:2])[0], x[1])
    torch.testing.assert_close(se.SentenceEncoder(se.model_dir())(texts[1:2])[0], x[1])
    assert enc([]).shape == (0, se.SENTENCE_DIM)


def test_the_cache_keeps_the_most_recent_texts_only():
    enc = se.SentenceEncoder(se.model_dir(), cache_size=2)
    enc(["one", "two", "three"])
    assert list(enc._cache) == ["two", "three"]


def test_a_missing_package_is_a_clear_error(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == se.PACKAGE else real(name)
    )
    with pytest.raises(RuntimeError, match="make setup"):
        se.model_dir()


def test_another_version_of_the_package_is_named_in_a_warning(monkeypatch):
    import importlib.metadata

    monkeypatch.setattr(importlib.metadata, "version", lambda name: "9.9.9")
    with pytest.warns(RuntimeWarning, match="9.9.9 is installed"):
        se.model_dir()
