"""The condition token: with ``TargetPointCondition`` the network's output does not depend on the ego speed."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from lfp_lightning.model import TargetPointCondition, TargetSpeedCondition
from lfp_lightning.model.recording import component_config
from lfp_lightning.variants import build
from model_helpers import MICRO, sensor_batch


def _outputs(speed_input: bool, speed: float) -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    net = build("D", dataclasses.replace(MICRO, ego_speed_input=speed_input)).eval()
    batch = sensor_batch(MICRO)
    batch.ego_speed = torch.full_like(batch.ego_speed, speed)
    with torch.no_grad():
        out = net(batch)
    return {"speed": out.speed, "lanes": out.lanes.points, "signal": out.signal}


@pytest.mark.parametrize("speed_input", [True, False])
def test_ego_speed_reaches_the_output_only_through_the_speed_condition(speed_input: bool) -> None:
    still, moving = _outputs(speed_input, 0.0), _outputs(speed_input, 9.0)
    for name in still:
        same = torch.equal(still[name], moving[name])
        assert same != speed_input, f"{name}: ego speed {'ignored' if same else 'used'} with speed_input={speed_input}"


def test_condition_layers_map_to_embed_dim_and_record_their_arguments() -> None:
    target = torch.tensor([[0.5, -0.25], [0.0, 1.0]])
    speed = torch.tensor([0.0, 10.0])
    with_speed, target_only = TargetSpeedCondition(16, speed_scale=5.0), TargetPointCondition(16)
    assert with_speed(target, speed).shape == target_only(target, speed).shape == (2, 16)
    # the speed column of the paper's condition is the ego speed over speed_scale
    expected = torch.cat([target, (speed / 5.0)[:, None]], 1) @ with_speed.weight.T + with_speed.bias
    torch.testing.assert_close(with_speed(target, speed), expected)
    assert component_config(target_only) == {
        "class_path": "lfp_lightning.model.condition.TargetPointCondition",
        "init_args": {"embed_dim": 16},
    }
    with pytest.raises(ValueError, match="speed_scale"):
        TargetSpeedCondition(16, speed_scale=0.0)


def test_image_branch_refuses_a_condition_of_another_width() -> None:
    from lfp_lightning.model import ImageBranch

    with pytest.raises(ValueError, match="condition layer gives 8 channels, embed_dim is 32"):
        ImageBranch(num_views=2, embed_dim=32, num_lanes=4, points_per_lane=8, condition=TargetPointCondition(8))
