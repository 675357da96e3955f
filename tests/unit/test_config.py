"""The configs refuse what no rollout could use, and say what to change."""

import pytest
from dexfactory.config import RandomizationConfig, RenderConfig, SimConfig, SuccessConfig
from dexfactory.distributions import Constant, Uniform
from dexfactory.skill.timing import SkillTiming
from pydantic import ValidationError


def test_the_success_hold_must_fit_the_skill_in_control_steps() -> None:
    SimConfig()  # the defaults leave room to pass
    with pytest.raises(ValidationError, match=r"success.hold_s \(1.5 s\) needs 16 control steps.*give 14 at 10 Hz"):
        SimConfig(success=SuccessConfig(hold_s=1.5))
    # 1.0 s of lift and no hold is longer in seconds than a 0.9 s hold, but only the last few lift steps
    # command the object above success.lift_height_m
    with pytest.raises(ValidationError, match=r"no episode could pass; shorten success.hold_s"):
        SimConfig(timing=SkillTiming(hold_s=0.0, lift_s=1.0), success=SuccessConfig(hold_s=0.9))


def test_object_placement_and_lighting_are_bounded() -> None:
    RandomizationConfig(object_x_m=Uniform(low=-0.2, high=0.2))
    with pytest.raises(ValidationError, match=r"object_y_m: .* allowed range \[-0.2, 0.2\]"):
        RandomizationConfig(object_y_m=Uniform(low=-0.5, high=0.5))
    with pytest.raises(ValidationError, match=r"light_intensity_scale: .* allowed range"):
        RandomizationConfig(light_intensity_scale=Constant(value=-1.0))
    with pytest.raises(ValidationError, match="camera_rotation_jitter_deg"):
        RandomizationConfig(camera_rotation_jitter_deg=Uniform(low=-90.0, high=90.0))


def test_each_camera_is_named_once() -> None:
    assert RenderConfig(cameras=("left", "right")).cameras == ("left", "right")
    with pytest.raises(ValidationError, match=r"camera\(s\) \['left'\] named more than once"):
        RenderConfig(cameras=("left", "right", "left"))
