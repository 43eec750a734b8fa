"""Run profiles: model sizes, training length and data size for each use.

* ``test`` — the unit tests: a network smaller than the ``tiny`` preset
  (ResNet-18, E=16, N_d=4, N_p=8, K=1) on tiny synthetic data; seconds a run.
* ``smoke`` — ``nox -s ablations`` on 2 CPU cores in under 15 minutes,
  SimTown data it generates itself (small images and few frames).
* ``cpu`` — the recipe that learns on 2 CPU cores (``configs/cpu.yaml``,
  ``docs/training_cpu.md``): ResNet-18 to ``layer3``, 4 × 64×128, E=64,
  N_d=8, N_p=20, K=1, point terms averaged, ``SlotOrderMatcher``, 10 epochs
  at batch 8 on 300 SimTown routes × 24 frames (half from perturbed poses,
  lane stations every 4 m). Its generated data adds ``town_eval`` routes as
  the test split (the shipped checkpoint's test set is generated apart, with
  its own seed, by ``scripts/train_cpu.sh``).
* ``full`` — a GPU: the paper preset (ResNet-50, 256×512, E=256, N_d=30,
  N_p=20, K=6), mixed precision, user data or a larger SimTown set.
* ``full_smoke`` — the ``full`` profile's model, precision and loss on a
  handful of batches (``scripts/gpu_ablation_smoke.sh``): that the GPU path
  runs end to end in minutes, not what the variants learn.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from lfp_lightning.training.loss_weights import PAPER_LOSS_WEIGHTS

__all__ = ["PAPER_LOSS_WEIGHTS", "PROFILES", "Profile", "get_profile", "with_budget"]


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
    point_reduction: str = "sum"  # LFPLoss point_reduction
    matcher: str = "hungarian"  # LFPLoss matcher: "hungarian" (HungarianMatcher) or "slot_order" (SlotOrderMatcher)
    min_lr_ratio: float = 0.01
    train_metrics_every_n_steps: int = 1
    gradient_clip_val: float | None = None

    def __post_init__(self) -> None:
        if self.matcher not in ("hungarian", "slot_order"):
            raise ValueError(
                f"profile {self.name!r}: matcher must be 'hungarian' or 'slot_order', got {self.matcher!r}"
            )
        if self.point_reduction not in ("sum", "mean"):
            raise ValueError(f"profile {self.name!r}: point_reduction must be 'sum' or 'mean'")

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
        if self.gradient_clip_val is not None:
            kwargs["gradient_clip_val"] = self.gradient_clip_val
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
    "cpu": Profile(
        name="cpu",
        model=dict(
            _SMALL_NET,
            backbone_stages=3,
            embed_dim=64,
            num_lanes=8,
            points_per_lane=20,
            num_heads=4,
            pillar_channels=32,
            image_size=(64, 128),
            ego_speed_input=False,
        ),
        max_epochs=10,
        batch_size=8,
        lr=1e-3,
        warmup_steps=200,
        limit_val_batches=40,
        seeds=3,
        point_reduction="mean",
        matcher="slot_order",
        min_lr_ratio=0.02,
        train_metrics_every_n_steps=50,
        gradient_clip_val=1.0,
        generate={  # every preset town (lfp generate's default): the eight training towns and town_eval
            "routes": 300,
            "frames_per_route": 24,
            "width": 128,
            "height": 64,
            "n_lanes": 8,
            "n_points": 20,
            "perturb": 0.5,
            "seed": 11,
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
PROFILES["full_smoke"] = dataclasses.replace(
    PROFILES["full"],
    name="full_smoke",
    max_epochs=1,
    batch_size=4,
    warmup_steps=5,
    limit_train_batches=20,
    limit_val_batches=4,
    limit_test_batches=8,
    num_workers=4,
    seeds=1,
    generate={  # all towns (town_eval is the test split), paper image size and lane sizes, few frames
        "routes": 18,
        "frames_per_route": 6,
        "width": 512,
        "height": 256,
        "n_lanes": 30,
        "n_points": 20,
        "seed": 3,
    },
)


def with_budget(profile: Profile, max_epochs: int | None) -> Profile:
    """``profile`` trained for ``max_epochs`` epochs instead (None: unchanged), named ``<name>-e<N>`` so that
    its runs keep folders of their own; the learning-rate schedule follows the shorter run. The SimTown data
    stays the base profile's (``sweeps.data.default_data_dir`` of ``profile``)."""
    if max_epochs is None or max_epochs == profile.max_epochs:
        return profile
    if max_epochs < 1:
        raise ValueError(f"--max-epochs: expected >= 1, got {max_epochs}")
    return dataclasses.replace(profile, name=f"{profile.name}-e{max_epochs}", max_epochs=max_epochs)


def get_profile(name: str) -> Profile:
    """The profile called ``name``; ``ValueError`` naming the known ones otherwise."""
    if name not in PROFILES:
        raise ValueError(f"profile: expected one of {sorted(PROFILES)}, got {name!r}")
    return PROFILES[name]
