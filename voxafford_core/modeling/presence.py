"""Whether an object affords a request at all: the presence head.

The mask decoder learns from requests that each training cloud can answer, so it marks some
region for any request. Asked for every affordance of a cloud (the class-level OpenAD
protocol: each point takes the affordance of its highest score), the answers to affordances a
cloud lacks compete with the real ones. The presence head factors the question in two that
each read one side only, so that neither the phrasing nor the shape has to be seen together
with the other:

    P(object affords request) = sum_c P(c | shape) sum_a P(a | request) carried[c, a]

``P(c | shape)``: a linear classifier over the training categories on the point backbone's
features of the scene (mean and max over points; the query plays no part); ``P(a | request)``:
a linear classifier over the 18 affordances on what ``VoxAffordConfig.presence_input`` names
(:func:`request_features`): the request's affordance tokens T, the LLM's ``<AFF_j>`` states
they are projected from, the request's sentence embedding
(:mod:`voxafford_core.modeling.sentence_encoder`), or T and that embedding side by side (the
shape plays no part: the shipped LLM reads the instruction only); ``carried``: which
affordances the training data gives each category. Fitted on the frozen model after stage 2
(:mod:`voxafford_core.training.presence`), it changes no mask.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from voxafford_core.modeling.config import PRESENCE_INPUTS
from voxafford_core.modeling.sentence_encoder import SENTENCE_DIM, sentence_encoder

#: What each presence input reads of a request, side by side in this order: ``tokens`` the
#: affordance tokens T, ``states`` the LLM's ``<AFF_j>`` states, ``sentence`` the sentence
#: embedding (the keys are :data:`~voxafford_core.modeling.config.PRESENCE_INPUTS`, which the
#: configs check against without importing torch).
INPUT_PARTS: dict[str, tuple[str, ...]] = {
    "tokens": ("tokens",),
    "llm_states": ("states",),
    "sentence": ("sentence",),
    "tokens_sentence": ("tokens", "sentence"),
}


def _parts(presence_input: str) -> tuple[str, ...]:
    if presence_input not in INPUT_PARTS:
        raise ValueError(f"unknown presence input {presence_input!r}; one of {PRESENCE_INPUTS}")
    return INPUT_PARTS[presence_input]


def reads_sentence(presence_input: str) -> bool:
    """Whether a head of this input reads the request's sentence embedding."""
    return "sentence" in _parts(presence_input)


def request_width(presence_input: str, *, num_tokens: int, dim: int, hidden: int) -> int:
    """The width of :func:`request_features` for ``num_tokens`` affordance tokens of width
    ``dim`` projected from LLM states of width ``hidden``."""
    widths = {"tokens": num_tokens * dim, "states": num_tokens * hidden, "sentence": SENTENCE_DIM}
    return sum(widths[part] for part in _parts(presence_input))


def request_features(
    presence_input: str,
    instructions: Sequence[str],
    tokens: torch.Tensor | None = None,
    states: torch.Tensor | None = None,
) -> torch.Tensor:
    """What the affordance classifier reads of the requests ``(Q, F)``: the ``tokens`` T
    ``(Q, K, D)`` or the LLM ``states`` ``(Q, K, H)`` side by side, the sentence embedding of
    each of ``instructions`` (the requests as the LLM reads them), or T and it side by side."""
    parts = []
    for part in _parts(presence_input):
        if part == "sentence":
            device = parts[0].device if parts else torch.device("cpu")
            parts.append(sentence_encoder()(instructions).to(device))
        else:
            parts.append(PresenceHead.token_features(tokens if part == "tokens" else states))
    return torch.cat(parts, dim=1)


class PresenceHead(nn.Module):
    """``PresenceHead(categories, affordances=18, point_dim=D, token_dim=F)``, ``F`` the width
    of what the affordance classifier reads (:func:`request_width`; ``K*D`` for the tokens).

    ``categories``: the names the category classifier tells apart, in order
    (:attr:`categories`). Inputs are standardised with the statistics of the features the head
    was fitted on (buffers).
    """

    def __init__(
        self, *, categories: tuple[str, ...], affordances: int, point_dim: int, token_dim: int
    ) -> None:
        super().__init__()
        if not categories:
            raise ValueError("a presence head needs at least one category")
        self.categories = tuple(categories)
        shape_dim = 2 * point_dim
        self.register_buffer("shape_mean", torch.zeros(shape_dim))
        self.register_buffer("shape_inv_std", torch.ones(shape_dim))
        self.register_buffer("token_mean", torch.zeros(token_dim))
        self.register_buffer("token_inv_std", torch.ones(token_dim))
        self.register_buffer("carried", torch.zeros(len(categories), affordances))
        self.category = nn.Linear(shape_dim, len(categories))
        self.affordance = nn.Linear(token_dim, affordances)

    @staticmethod
    def shape_features(point_features: torch.Tensor) -> torch.Tensor:
        """``(B, 2 D)``: mean and max over the points of ``point_features (B, N, D)``."""
        f = point_features.float()
        return torch.cat([f.mean(dim=1), f.amax(dim=1)], dim=-1)

    @staticmethod
    def token_features(tokens: torch.Tensor) -> torch.Tensor:
        """``(Q, K D)``: the affordance tokens (or LLM states) ``(Q, K, D)`` side by side."""
        return tokens.float().reshape(tokens.shape[0], -1)

    def category_logits(self, shape_features: torch.Tensor) -> torch.Tensor:
        return self.category((shape_features.float() - self.shape_mean) * self.shape_inv_std)

    def affordance_logits(self, token_features: torch.Tensor) -> torch.Tensor:
        return self.affordance((token_features.float() - self.token_mean) * self.token_inv_std)

    def category_probs(self, shape_features: torch.Tensor) -> torch.Tensor:
        """``(B, C)`` over :attr:`categories`."""
        return torch.softmax(self.category_logits(shape_features), dim=-1)

    def affordance_probs(self, token_features: torch.Tensor) -> torch.Tensor:
        """``(Q, 18)`` over the affordances."""
        return torch.softmax(self.affordance_logits(token_features), dim=-1)

    def forward(self, category_probs: torch.Tensor, token_features: torch.Tensor) -> torch.Tensor:
        """Presence probabilities ``(Q,)`` of the requests ``token_features (Q, K D)`` on the
        scene of ``category_probs (C,)``."""
        return (self.affordance_probs(token_features) @ self.carried.T) @ category_probs.float()
