"""Run profiles: model sizes, training length and data size for each use.

* ``test`` — the unit tests: a network smaller than the ``tiny`` preset
  (ResNet-18, E=16, N_d=4, N_p=8, K=1) on tiny synthetic data; seconds a run.
* ``smoke`` — ``nox -s ablations`` on 2 CPU cores in under 15 minutes,
  SimTown data it generates itself (small images and few frames).
* ``full`` — a GPU: the paper preset (ResNet-50, 256×512, E=256, N_d=30,
  N_p=20, K=6), mixed precision, user data or a larger SimTown set.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["PAPER_LOSS_WEIGHTS", "PROFILES", "VARIANTS", "Profile", "get_profile"]

# the ablation ids of lfp_lightning.variants (kept here so that sweep tools start without torch)
VARIANTS = ("A", "B", "C", "D")

# Paper Sec. III-F, gamma:delta:epsilon:varepsilon:zeta:eta:theta:iota = 3:2:1:3:4:5:1:0.1 (LFPLoss arguments)
PAPER_LOSS_WEIGHTS: dict[str, float] = {
    "gamma": 3.0,
    "delta": 2.0,
    "epsilon": 1.0,
    "varepsilon": 3.0,
    "zeta": 4.0,
    "eta": 5.0,
    "theta": 1.0,
    "iota": 0.1,
}


@dataclass(frozen=True)
class Profile:
    """How big and how long one training run is.

    ``model`` is a ``lfp_lightning.variants`` preset name or a mapping of
    ``ModelConfig`` fields. ``generate`` holds the ``lfp generate`` options
    used when a sweep has to make its own SimTown data.
    """

    name: str
    model: str | dict[str, Any]
    max_epochs: int
    batch_size: int
    lr: float = 1e-3
    warmup_steps: int = 5
    limit_train_batches: int | float | None = None
    limit_val_batches: int | float | None = None
    limit_test_batches: int | float | None = None
    accelerator: str = "cpu"
    precision: str = "32-true"
    num_workers: int = 0
    seeds: int = 2
    generate: dict[str, Any] = field(default_factory=dict)

    def trainer_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``lightning.pytorch.Trainer`` for this profile."""
        kwargs: dict[str, Any] = {
            "max_epochs": self.max_epochs,
            "accelerator": self.accelerator,
            "devices": 1,
            "precision": self.precision,
            "num_sanity_val_steps": 0,
            "log_every_n_steps": 1,
        }
        for name in ("limit_train_batches", "limit_val_batches", "limit_test_batches"):
            value = getattr(self, name)
            if value is not None:
                kwargs[name] = value
        return kwargs


_SMALL_NET = {
    "backbone": "resnet18",
    "embed_dim": 16,
    "num_lanes": 4,
    "points_per_lane": 8,
    "num_layers": 1,
    "num_heads": 2,
    "pillar_channels": 16,
    "max_points_per_pillar": 16,
}

PROFILES: dict[str, Profile] = {
    "test": Profile(name="test", model=dict(_SMALL_NET, image_size=(64, 128)), max_epochs=2, batch_size=2, seeds=1),
    "smoke": Profile(
        name="smoke",
        model=dict(_SMALL_NET, embed_dim=32, num_lanes=6, points_per_lane=10, image_size=(64, 128)),
        max_epochs=3,
        batch_size=4,
        seeds=2,
        generate={
            "towns": ["town_grid", "town_spider", "town_random", "town_eval"],
            "routes": 8,
            "frames_per_route": 6,
            "width": 128,
            "height": 64,
            "n_lanes": 6,
            "n_points": 10,
            "seed": 0,
        },
    ),
    "full": Profile(
        name="full",
        model="paper",
        max_epochs=30,
        batch_size=8,
        lr=2e-4,
        warmup_steps=500,
        accelerator="auto",
        precision="bf16-mixed",
        num_workers=8,
        seeds=3,
        generate={"routes": 400, "frames_per_route": 40, "width": 512, "height": 256, "n_lanes": 30, "n_points": 20},
    ),
}


def get_profile(name: str) -> Profile:
    """The profile called ``name``; ``ValueError`` naming the known ones otherwise."""
    if name not in PROFILES:
        raise ValueError(f"profile: expected one of {sorted(PROFILES)}, got {name!r}")
    return PROFILES[name]
