"""wam.policies.world_action_model.config: named configs, the four variants, validation, serialisation."""

import pytest

from wam.policies.world_action_model.config import (
    CONFIGS,
    VARIANTS,
    WAN22_TI2V_5B_TRANSFORMER,
    WAMConfig,
    WanBackboneConfig,
    get_config,
)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_variants_are_switch_settings(variant):
    cfg = get_config("tiny", variant)
    assert cfg.variant == variant
    assert cfg.has_video == (variant != "action_only")


def test_condition_without_alignment_is_the_fifth_cell():
    cfg = get_config("tiny", "joint", align=0.0)
    assert cfg.variant == "condition_only" and cfg.has_video


def test_clip_geometry_matches_the_batch_contract():
    cfg = get_config("wan22_ti2v_5b")
    assert (cfg.video_frames, cfg.latent_frames, cfg.latent_size, cfg.tokens_per_frame) == (
        33,
        9,
        (10, 20),
        50,
    )
    sf = get_config("wan22_ti2v_5b", "self_feedback")
    assert (sf.n_video_blocks, sf.video_frames, sf.latent_frames) == (5, 41, 11)


def test_round_trip_through_a_dict():
    from wam.core.schema import from_dict, to_dict

    cfg = get_config("tiny", "self_feedback", window=2, align=0.5)
    assert from_dict(WAMConfig, to_dict(cfg)) == cfg
    with pytest.raises(ValueError, match="unknown key 'lambda_video'"):
        from_dict(WAMConfig, {**to_dict(cfg), "lambda_video": 1.0})
    with pytest.raises(ValueError, match="backbone.num_layers must be an integer"):
        from_dict(WAMConfig, {**to_dict(cfg), "backbone": {**to_dict(cfg.backbone), "num_layers": 2.5}})


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"self_feedback": True, "condition": False}, "needs condition=True"),
        ({"align": -1.0}, "align"),
        ({"window": 0}, "window"),
        ({"frames_per_block": 6}, "multiple of 4"),
        ({"image_size": (60, 128)}, "image_size"),
        ({"pixel_patch": 8}, "latent channels"),
        ({"feedback_dropout": 0.5}, "feedback_dropout=0.5 is set but self_feedback=False"),
        ({"feedback_noise": 0.3}, "feedback_noise=0.3 is set but self_feedback=False"),
        ({"self_feedback": True, "feedback_dropout": 1.5}, "feedback_dropout=1.5: expected a number in"),
    ],
)
def test_invalid_configs_are_rejected_when_built(changes, message):
    with pytest.raises(ValueError, match=message):
        CONFIGS["tiny"].replace(**changes)


def test_backbone_config_from_the_5b_diffusers_config():
    b = WanBackboneConfig.from_diffusers(
        {"_class_name": "WanTransformer3DModel", **WAN22_TI2V_5B_TRANSFORMER}
    )
    assert b.inner_dim == 3072 and b.num_layers == 30 and b.in_channels == 48
    with pytest.raises(ValueError, match="image_dim"):
        WanBackboneConfig.from_diffusers({**WAN22_TI2V_5B_TRANSFORMER, "image_dim": 1280})
    with pytest.raises(KeyError, match="unknown variant"):
        get_config("tiny", "dreamzero")
