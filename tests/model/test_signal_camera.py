"""SignalCameraHead: shapes, bad input, LFPNet's optional signal head, and that it learns tiny lamps."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from lfp_lightning.core.structures import Signal
from lfp_lightning.data.rig import SensorRig, signal_camera
from lfp_lightning.model import LFPNet, SignalCameraHead
from lfp_lightning.variants import build
from model_helpers import MICRO, sensor_batch


def test_logits_shape_and_bad_input() -> None:
    head = SignalCameraHead(backbone_stages=1, pool=(2, 2), hidden=16)
    assert head(torch.zeros(3, 3, 48, 64, dtype=torch.uint8)).shape == (3, len(Signal))
    with pytest.raises(ValueError, match="uint8"):
        head(torch.zeros(3, 3, 48, 64))
    with pytest.raises(ValueError, match=r"\[B, 3, H, W\]"):
        head(torch.zeros(3, 48, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match="pool"):
        SignalCameraHead(pool=(0, 2))


def test_lfpnet_takes_the_signal_from_its_signal_head() -> None:
    base = build("D", MICRO)
    head = SignalCameraHead(backbone_stages=1, pool=(2, 2), hidden=16)
    net = LFPNet(base.image_branch, base.lidar_branch, base.fusion, base.heads, signal_head=head).eval()
    sensors = sensor_batch(MICRO)
    with pytest.raises(ValueError, match="--signal-camera"):
        net(sensors)
    signal_image = torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8)
    with torch.no_grad():
        out = net(dataclasses.replace(sensors, signal_image=signal_image))
        plain = base.eval()(sensors)
        assert torch.equal(out.signal, head(signal_image))
        assert torch.equal(out.speed, plain.speed)  # the rest of the network is unchanged
        assert not torch.equal(out.signal, plain.signal)


def test_rig_mismatch_names_what_the_network_cannot_read() -> None:
    """``LFPNet.rig_mismatch``: None for a rig it reads; the camera count, or a missing signal camera, otherwise."""
    base = build("D", MICRO)
    four = SensorRig.default(width=64, height=32)
    rig = SensorRig(four.cameras[: MICRO.num_views], four.lidar)
    assert base.rig_mismatch(rig) is None
    assert "4 cameras" in str(base.rig_mismatch(four)) and f"{MICRO.num_views} views" in str(base.rig_mismatch(four))
    head = SignalCameraHead(backbone_stages=1, pool=(2, 2), hidden=16)
    net = LFPNet(base.image_branch, base.lidar_branch, base.fusion, base.heads, signal_head=head)
    assert "signal camera" in str(net.rig_mismatch(rig))
    assert net.rig_mismatch(rig.with_signal(signal_camera())) is None


def _lamp_images(generator: torch.Generator, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Dark 32x32 images, each with one 2x2 lit lamp (green, yellow or red) at a random place, or none."""
    images = torch.randint(0, 40, (n, 3, 32, 32), dtype=torch.uint8, generator=generator)
    labels = torch.randint(0, 4, (n,), generator=generator)
    colours = {1: (40, 230, 60), 2: (240, 200, 30), 3: (240, 30, 30)}
    for i in range(n):
        state = int(labels[i])
        if state:
            y, x = (int(v) for v in torch.randint(4, 28, (2,), generator=generator))
            images[i, :, y : y + 2, x : x + 2] = torch.tensor(colours[state], dtype=torch.uint8)[:, None, None]
    return images, labels


def test_it_learns_to_read_two_pixel_lamps() -> None:
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    head = SignalCameraHead(backbone_stages=1, pool=(2, 2), hidden=32)
    optimiser = torch.optim.AdamW(head.parameters(), lr=3e-3)
    for _ in range(60):
        images, labels = _lamp_images(generator, 32)
        loss = torch.nn.functional.cross_entropy(head(images), labels)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    images, labels = _lamp_images(generator, 200)
    with torch.no_grad():
        accuracy = float((head.eval()(images).argmax(-1) == labels).float().mean())
    assert accuracy > 0.9, accuracy
