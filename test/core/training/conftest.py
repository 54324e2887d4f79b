"""A handful of generated shapes (4 categories x 2, one partial view each), made once."""

from __future__ import annotations

from pathlib import Path

import pytest

from voxafford_core.data.generate import GeneratorConfig, generate


@pytest.fixture(scope="session")
def mini_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mini_data")
    generate(
        GeneratorConfig(
            out=str(out),
            seed=3,
            shapes_per_class=2,
            val_fraction=0.5,
            views_per_shape=1,
            dense_points=4096,
            categories=("mug", "knife", "chair", "bottle"),
            progress=False,
        )
    )
    return out
