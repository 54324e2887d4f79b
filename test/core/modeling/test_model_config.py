"""Configuration validation and the config.json round trip."""

from __future__ import annotations

import json

import pytest

from voxafford_core.config import from_dict, to_dict
from voxafford_core.modeling.config import (
    AblationConfig,
    DecoderConfig,
    LanguageModelConfig,
    PointBackboneConfig,
    VoxAffordConfig,
    VoxelEncoderConfig,
)


@pytest.mark.parametrize(
    ("factory", "field"),
    [
        (lambda: AblationConfig(llm_input="image"), "llm_input"),
        (lambda: AblationConfig(scales=(8,)), "scales"),
        (lambda: AblationConfig(scales=()), "scales"),
        (lambda: AblationConfig(gate="none"), "gate"),
        (lambda: DecoderConfig(dim=30, num_heads=4), "dim"),
        (lambda: LanguageModelConfig(source="directory"), "path"),
        (lambda: LanguageModelConfig(query_template="no placeholder"), "query_template"),
        (lambda: LanguageModelConfig(lora_dropout=1.5), "lora_dropout"),
        (lambda: VoxelEncoderConfig(channels=(8, 16)), "channels"),
        (lambda: PointBackboneConfig(channels=(8, 16), blocks=(1,)), "blocks"),
        (lambda: VoxAffordConfig(num_points=0), "num_points"),
    ],
)
def test_invalid_values_name_the_field(factory, field):
    with pytest.raises(ValueError, match=field):
        factory()


def test_every_field_has_a_description():
    import dataclasses

    from voxafford_core.modeling import config as cfgmod

    for cls in (
        cfgmod.PointEncoderConfig,
        cfgmod.LanguageModelConfig,
        cfgmod.VoxelEncoderConfig,
        cfgmod.FusionConfig,
        cfgmod.PropagationConfig,
        cfgmod.PointBackboneConfig,
        cfgmod.DecoderConfig,
        cfgmod.AblationConfig,
        cfgmod.VoxAffordConfig,
    ):
        for f in dataclasses.fields(cls):
            assert f.metadata.get("description"), f"{cls.__name__}.{f.name}"


def test_json_round_trip_rebuilds_equal_config():
    cfg = VoxAffordConfig(ablation=AblationConfig(scales=(32, 32, 32), aggregation="concat"))
    back = from_dict(VoxAffordConfig, json.loads(json.dumps(to_dict(cfg))))
    assert back == cfg
    assert back.ablation.scales == (32, 32, 32) and back.num_aff_tokens == 3
