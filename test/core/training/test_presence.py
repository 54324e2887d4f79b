"""The presence head: its probabilities, its checkpoints, its fit, and evaluate's use of it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from voxafford_core.checkpoint import save_checkpoint
from voxafford_core.data.affordances import AFFORDANCES
from voxafford_core.evaluate import OOD_PAIRS
from voxafford_core.modeling.presence import PresenceHead, request_width
from voxafford_core.modeling.sentence_encoder import SENTENCE_DIM, sentence_encoder
from voxafford_core.predictor import AffordancePredictor
from voxafford_core.training import presence
from voxafford_core.training.config import PresenceConfig, load_config

TEXTS = ["grasp the mug by its handle", "cut with it", "pour from the bottle"]
CATEGORIES = ("bottle", "knife", "mug")


def _with_head(seed: int = 0, presence_input: str = "tokens") -> AffordancePredictor:
    """The tiny preset with a random, confident head reading ``presence_input``."""
    pred = AffordancePredictor.from_preset("tiny", seed=0, llm_precision="float32")
    model = pred.model
    d = model.config.decoder.dim
    torch.manual_seed(seed)
    head = PresenceHead(
        categories=CATEGORIES,
        affordances=len(AFFORDANCES),
        point_dim=d,
        token_dim=request_width(
            presence_input,
            num_tokens=model.config.num_aff_tokens,
            dim=d,
            hidden=model.language_model.hidden_size,
        ),
    )
    with torch.no_grad():
        head.carried[2, AFFORDANCES.index("grasp")] = 1.0
        head.carried[1, AFFORDANCES.index("cut")] = 1.0
        head.affordance.weight.mul_(30.0)
        head.category.weight.mul_(30.0)
    model.presence = head.eval()
    model.config.presence_categories = CATEGORIES
    model.config.presence_input = presence_input
    return pred


def _cloud(n: int = 300, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32) * 0.1


def test_what_is_known_of_the_object_restricts_the_category_the_head_sees():
    pred = _with_head()
    pts = _cloud()
    pred.set_scene(pts)
    free = pred.category_probabilities()
    assert list(free) == sorted(free, key=free.get, reverse=True)
    assert sum(free.values()) == pytest.approx(1.0, abs=1e-5)
    _, p_free = pred.query(TEXTS, return_presence=True)
    # Said to be a knife (or a knife or a teapot, which the head does not know): the head's
    # probabilities are the knife's alone, and the presence and the hint follow.
    for known in (["knife"], ["knife", "teapot"], "knife"):
        pred.set_scene(pts, categories=known)
        assert pred.category_probabilities()["knife"] == pytest.approx(1.0)
        assert pred.scene_category()[0] == "knife" and pred.hint("cut with it") == "knife"
    _, p_knife = pred.query(TEXTS, return_presence=True)
    assert not np.allclose(p_knife, p_free)
    # Nothing the head knows: nothing restricted.
    pred.set_scene(pts, categories=["teapot"])
    assert pred.category_probabilities() == pytest.approx(free)
    # "" tells no category.
    assert pred.hint("cut with it", "") is None


def test_presence_is_the_category_and_affordance_probabilities_through_the_table():
    pred = _with_head()
    assert pred.has_presence
    plain = AffordancePredictor.from_preset("tiny", seed=0, llm_precision="float32")
    pts = _cloud()
    pred.set_scene(pts)
    plain.set_scene(pts)
    scores, p = pred.query(TEXTS, return_presence=True)
    # The masks are unchanged but for "cut with it", which names no object and is told the
    # category the head sees.
    told = pred.hint("cut with it")
    assert told in CATEGORIES and pred.hint("grasp the mug by its handle") is None
    np.testing.assert_allclose(scores, plain.query(TEXTS, category=told), rtol=1e-6)
    # By hand: sum_c P(c | shape) sum_a P(a | request) carried[c, a].
    head = pred.model.presence
    shape, tokens = pred.presence_inputs(TEXTS)
    with torch.no_grad():
        pc = head.category_probs(shape)[0]
        pa = head.affordance_probs(tokens)
    expected = (pa @ head.carried.T @ pc).numpy()
    np.testing.assert_allclose(p, expected, rtol=1e-5, atol=1e-7)
    assert p.shape == (3,) and np.all((p >= 0) & (p <= 1))
    name, prob = pred.scene_category()
    assert name == CATEGORIES[int(pc.argmax())] and prob == pytest.approx(float(pc.max()))
    one, p0 = pred.query(TEXTS[1], return_presence=True)
    assert one.shape == (300,) and p0 == pytest.approx(float(p[1]), abs=1e-6)
    # A shape certain to be a mug, a request certain to be "grasp": presence 1; "cut": 0.
    with torch.no_grad():
        certain_mug = torch.zeros(len(CATEGORIES))
        certain_mug[2] = 1.0
        grasp = torch.full((1, len(AFFORDANCES)), -1e4)
        grasp[0, AFFORDANCES.index("grasp")] = 0.0
        cut = torch.full((1, len(AFFORDANCES)), -1e4)
        cut[0, AFFORDANCES.index("cut")] = 0.0
        head.affordance_logits = lambda f, rows=None: grasp
        assert float(head(certain_mug, tokens[:1])) == pytest.approx(1.0)
        head.affordance_logits = lambda f, rows=None: cut
        assert float(head(certain_mug, tokens[:1])) == pytest.approx(0.0)


def test_a_head_that_reads_the_llm_states_gets_them_and_keeps_them_in_its_checkpoint(tmp_path):
    pred = _with_head(presence_input="llm_states")
    model, head = pred.model, pred.model.presence
    hidden, k = model.language_model.hidden_size, model.config.num_aff_tokens
    assert hidden != model.config.decoder.dim  # the two inputs cannot be mistaken for each other
    pts = _cloud(seed=2)
    pred.set_scene(pts)
    _, p = pred.query(TEXTS, return_presence=True)
    # By hand, from the LLM's states of the instructions as the predictor words them.
    scene = pred._scenes[0][0]
    with torch.no_grad():
        states = model.instruction_states(scene, pred._instructions(TEXTS, None))
        pc = head.category_probs(pred.presence_inputs([])[0])[0]
        expected = head(pc, states.reshape(len(TEXTS), -1)).numpy()
    np.testing.assert_allclose(p, expected, rtol=1e-4, atol=1e-6)
    assert pred.presence_inputs(TEXTS)[1].shape == (3, k * hidden)
    save_checkpoint(model, tmp_path)
    loaded = AffordancePredictor.from_checkpoint(tmp_path, llm_precision="float32")
    assert loaded.model.config.presence_input == "llm_states"
    loaded.set_scene(pts)
    np.testing.assert_allclose(loaded.query(TEXTS, return_presence=True)[1], p, rtol=1e-6)


def test_a_head_that_reads_sentences_gets_the_tokens_and_the_embedding_side_by_side(tmp_path):
    pred = _with_head(presence_input="tokens_sentence")
    model, head = pred.model, pred.model.presence
    k, d = model.config.num_aff_tokens, model.config.decoder.dim
    assert head.affordance.in_features == k * d + SENTENCE_DIM
    pts = _cloud(seed=4)
    pred.set_scene(pts)
    _, p = pred.query(TEXTS, return_presence=True)
    # By hand: T side by side, then the embedding of each request as the LLM reads it.
    shape, request = pred.presence_inputs(TEXTS)
    instructions = pred._instructions(TEXTS, None)
    assert request.shape == (3, k * d + SENTENCE_DIM)
    torch.testing.assert_close(request[:, k * d :], sentence_encoder()(instructions))
    with torch.inference_mode():
        tokens, _ = pred._tokens(pred._scenes[0][0], instructions)
    torch.testing.assert_close(request[:, : k * d], tokens.reshape(3, -1).float())
    with torch.no_grad():
        expected = head(head.category_probs(shape)[0], request).numpy()
    np.testing.assert_allclose(p, expected, rtol=1e-5, atol=1e-7)
    # The embedding moves the presence: the same tokens with another request's embedding.
    with torch.no_grad():
        swapped = torch.cat([request[:, : k * d], request[[1, 2, 0], k * d :]], dim=1)
        assert not np.allclose(head(head.category_probs(shape)[0], swapped).numpy(), p)
    save_checkpoint(model, tmp_path)
    loaded = AffordancePredictor.from_checkpoint(tmp_path, llm_precision="float32")
    assert loaded.model.config.presence_input == "tokens_sentence"
    loaded.set_scene(pts)
    np.testing.assert_allclose(loaded.query(TEXTS, return_presence=True)[1], p, rtol=1e-6)


def test_a_model_without_a_head_answers_none():
    pred = AffordancePredictor.from_preset("tiny", seed=0)
    assert not pred.has_presence
    pred.set_scene(_cloud())
    scores, p = pred.query(TEXTS, return_presence=True)
    assert p is None and pred.scene_category() is None
    np.testing.assert_array_equal(scores, pred.query(TEXTS))


def test_a_checkpoint_keeps_the_head(tmp_path):
    pred = _with_head(seed=3)
    save_checkpoint(pred.model, tmp_path)
    # float32 as the original: a bf16 LLM on a CPU that has it would round differently.
    loaded = AffordancePredictor.from_checkpoint(tmp_path, llm_precision="float32")
    assert loaded.model.presence.categories == CATEGORIES
    pts = _cloud(seed=1)
    pred.set_scene(pts)
    loaded.set_scene(pts)
    a, pa = pred.query(TEXTS, return_presence=True)
    b, pb = loaded.query(TEXTS, return_presence=True)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a, b)
    assert loaded.scene_category() == pred.scene_category()


def test_a_classifier_fit_learns_separable_classes_and_reports_held_out_rows():
    gen = torch.Generator().manual_seed(0)
    labels = torch.randint(0, 3, (600,), generator=gen)
    centres = 3.0 * torch.randn(3, 8, generator=gen)
    features = centres[labels] + torch.randn(600, 8, generator=gen)
    held = torch.arange(600) % 5 == 0
    layer = torch.nn.Linear(8, 3)
    cfg = PresenceConfig(steps=200)
    mean, _, report = presence.fit_classifier(layer, features, labels, held, cfg)
    assert report["held_out_accuracy"] > 0.95 and report["held_out_rows"] == 120
    torch.testing.assert_close(mean, features[~held].mean(0))
    with pytest.raises(ValueError, match="held-out"):
        presence.fit_classifier(layer, features, labels, torch.zeros(600, dtype=bool), cfg)


def test_every_configurable_input_has_its_parts_and_widths():
    from voxafford_core.modeling.config import PRESENCE_INPUTS
    from voxafford_core.modeling.presence import INPUT_PARTS, reads_sentence

    assert tuple(INPUT_PARTS) == PRESENCE_INPUTS
    widths = {p: request_width(p, num_tokens=3, dim=8, hidden=20) for p in PRESENCE_INPUTS}
    assert widths == {
        "tokens": 24,
        "llm_states": 60,
        "sentence": SENTENCE_DIM,
        "tokens_sentence": 24 + SENTENCE_DIM,
    }
    assert [p for p in PRESENCE_INPUTS if reads_sentence(p)] == ["sentence", "tokens_sentence"]
    with pytest.raises(ValueError, match="unknown presence input"):
        request_width("T", num_tokens=3, dim=8, hidden=20)


def test_presence_config_rejects_bad_values():
    with pytest.raises(ValueError, match="instructions"):
        PresenceConfig(instructions=0)
    with pytest.raises(ValueError, match="weight_decay"):
        PresenceConfig(weight_decay=-1.0)
    with pytest.raises(ValueError, match="affordance_weight_decays"):
        PresenceConfig(affordance_weight_decays=())
    with pytest.raises(ValueError, match="affordance_input"):
        PresenceConfig(affordance_input="states")
    from voxafford_core.modeling.config import VoxAffordConfig

    with pytest.raises(ValueError, match="presence_input"):
        VoxAffordConfig(presence_input="T")


@pytest.mark.parametrize("request_input", ["tokens", "llm_states", "sentence", "tokens_sentence"])
def test_the_fit_runs_on_training_data_and_ships_a_head(mini_data, tmp_path, request_input):
    from voxafford_core.training.train import _StageData

    cfg = load_config(
        None,
        [
            "preset=tiny",
            f"data_dir={mini_data}",
            "presence.steps=100",
            "presence.instructions=200",
            "presence.transfer_instructions=60",
            "presence.affordance_weight_decays=[0.001,1.0]",
            f"presence.affordance_input={request_input}",
            "hold_out_ood=true",
        ],
    )
    source = tmp_path / "stage2"
    save_checkpoint(AffordancePredictor.from_preset("tiny", seed=0).model, source)
    before_rng = torch.random.get_rng_state()
    path = presence.fit(cfg, source, tmp_path / "out", progress=False)
    assert torch.equal(torch.random.get_rng_state(), before_rng)  # the caller's state kept
    report = json.loads((tmp_path / "out" / presence.REPORT_NAME).read_text())
    data = _StageData(cfg, 2, 256)
    samples = data.dataset.samples
    carried = {(s.category, s.affordance) for s in samples}
    assert report["categories"] == sorted({c for c, _ in carried})
    assert report["carried_pairs"] == len(carried)
    assert not carried & set(OOD_PAIRS)  # the held-out pairs are not in the table
    assert report["category"]["fit_rows"] + report["category"]["held_out_rows"] == len(data.groups)
    assert report["affordance"]["fit_rows"] + report["affordance"]["held_out_rows"] == 200
    # The weight decay is the candidate that carried best between the two grammars.
    transfer = report["affordance"]["transfer_accuracy"]
    assert set(transfer) == {"0.001", "1.0"}
    assert report["affordance"]["weight_decay"] == max((0.001, 1.0), key=lambda d: transfer[str(d)])
    # The categories of these shapes are told apart far better than by chance.
    assert report["category"]["fit_accuracy"] > 0.9
    loaded = AffordancePredictor.from_checkpoint(path)
    head = loaded.model.presence
    assert loaded.has_presence and head.categories == tuple(report["categories"])
    # The classifier reads what it was fitted on, and the checkpoint says which.
    model = loaded.model
    k, d, hidden = model.config.num_aff_tokens, model.config.decoder.dim, 0
    hidden = model.language_model.hidden_size
    width = {
        "tokens": k * d,
        "llm_states": k * hidden,
        "sentence": SENTENCE_DIM,
        "tokens_sentence": k * d + SENTENCE_DIM,
    }[request_input]
    assert head.affordance.in_features == width
    assert model.config.presence_input == request_input
    for c, a in carried:
        assert head.carried[head.categories.index(c), AFFORDANCES.index(a)] == 1.0
    assert int(head.carried.sum()) == len(carried)
    # Everything but the head is the source checkpoint's.
    before = AffordancePredictor.from_checkpoint(source)
    pts = samples[0].points
    loaded.set_scene(pts)
    before.set_scene(pts)
    told = loaded.hint("cut with it")
    assert told in head.categories
    np.testing.assert_array_equal(loaded.query(TEXTS), before.query(TEXTS, category=told))


def test_evaluate_labels_points_with_presence_and_scores_the_masks_alone_beside():
    from voxafford_core.evaluate import EvalCloud, evaluate

    class Fixed:
        """Two affordances marked everywhere: 'grasp' with presence 1, 'cut' with presence 0.1
        but a higher mask score."""

        has_presence = True

        def set_scene(self, points):
            self.n = len(points)

        def query(self, texts, *, return_presence=False):
            assert len(texts) == len(AFFORDANCES)  # one templated request per affordance
            scores = np.zeros((len(texts), self.n), np.float32)
            p = np.full(len(texts), 0.5, np.float32)
            scores[AFFORDANCES.index("grasp")], p[AFFORDANCES.index("grasp")] = 0.8, 1.0
            scores[AFFORDANCES.index("cut")], p[AFFORDANCES.index("cut")] = 0.9, 0.1
            return (scores, p) if return_presence else scores

    n = 50
    labels = np.full(n, AFFORDANCES.index("grasp"), np.int64)
    cloud = EvalCloud(
        shape_id="m0",
        category="mug",
        points=np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32),
        labels=labels,
        masks={"grasp": np.ones(n, bool)},
        view="",
        position=0,
    )
    metrics, _ = evaluate(Fixed(), [cloud], split="closed", progress=False)
    # With presence every point is "grasp" (right); the masks alone call every point "cut".
    assert metrics["class"]["Acc"] == pytest.approx(100.0)
    assert metrics["class_masks_only"]["Acc"] == pytest.approx(0.0)
    assert metrics["instance"]["mIoU"] == pytest.approx(100.0)  # the mask, not gated
