"""The paper's ablation variants (Table V) as a registry of named component sets.

=====  ==========================  ==================  ===========
id     lane prior (CLM)            fusion (CQF)        LiDAR (LFE)
=====  ==========================  ==================  ===========
A      ``RandomLanePrior``         ``LFPFusion``       ``LidarBranch``
B      ``CLMLanePrior``            ``EqualFusion``     ``LidarBranch``
C      ``CLMLanePrior``            ``CameraOnlyFusion`` none
D      ``CLMLanePrior``            ``LFPFusion``       ``LidarBranch``
=====  ==========================  ==================  ===========

A ``Variant`` holds one factory per part of an ``LFPNet`` (lane prior,
condition token, LiDAR branch or none, fusion, heads), each called with the
sizes of a ``ModelConfig``; ``build(name_or_variant, config)`` assembles the
network. ``VARIANTS`` is the registry (a read-only mapping, name -> variant)
that the sweeps, ``lfp quickstart``, ``lfp bench`` and ``lfp evaluate`` read.
A variant E from your own code::

    from lfp_lightning import variants

    variants.register("E", variants.Variant(
        keeps={"CLM", "LFE"}, summary="D with my fusion",
        fusion=lambda c: MyFusion(c.embed_dim)))
    net = variants.build("E", "tiny")

An installed package adds variants for every process (the CLI's, the sweeps'
workers) through the entry-point group ``lfp_lightning.variants``: an entry
``E = "my_package.variants:VARIANT_E"`` names a ``Variant`` object.
``configs/variants/`` expresses A–D for ``lfp fit`` through ``class_path``.

Importing this module does not import torch (the model is imported when a
factory runs), so that sweep tools start without it.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import re
from collections.abc import Callable, Iterable, Iterator, Mapping
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from torch import nn

    from lfp_lightning.model import LFPHeads, LFPNet, LidarBranch, QueryFeatureFusion

__all__ = [
    "ENTRY_POINT_GROUP",
    "PAPER_MODULES",
    "PRESETS",
    "VARIANTS",
    "EntryPointLike",
    "ModelConfig",
    "Variant",
    "VariantRegistry",
    "build",
    "camera_only_fusion",
    "clm_lane_prior",
    "condition_token",
    "equal_fusion",
    "get_variant",
    "installed_entry_points",
    "lfe_branch",
    "lfp_fusion",
    "lfp_heads",
    "random_lane_prior",
    "register",
    "resolve_config",
    "unregister",
]

ENTRY_POINT_GROUP = "lfp_lightning.variants"
PAPER_MODULES = ("CLM", "CQF", "LFE")  # the modules Table V switches off one at a time
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")  # names become run-folder and row names


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of an LFP network (docs/model.md)."""

    backbone: str = "resnet18"
    backbone_weights: str | None = None
    backbone_stages: int = 4  # residual stages kept (4: stride 32; 3: stride 16)
    num_views: int = 4
    image_size: tuple[int, int] = (128, 256)  # H, W in pixels (what the data must provide)
    embed_dim: int = 64  # E
    num_lanes: int = 12  # N_d
    points_per_lane: int = 20  # N_p (both edges)
    num_layers: int = 1  # K
    num_heads: int = 4
    dropout: float = 0.0
    prior_pool_size: tuple[int, int] = (2, 4)  # CLM token-map pooling; the map (H/32, W/32) must divide by it
    pillar_channels: int = 64
    max_points_per_pillar: int = 32
    pillar_size: tuple[float, float, float] = (0.5, 0.5, 8.0)
    ego_speed_input: bool = True  # condition token of target point + ego speed (paper); False: target point only


PRESETS: dict[str, ModelConfig] = {
    "tiny": ModelConfig(),
    "paper": ModelConfig(
        backbone="resnet50",
        image_size=(256, 512),
        embed_dim=256,
        num_lanes=30,
        points_per_lane=20,
        num_layers=6,
        num_heads=8,
        dropout=0.1,
    ),
}


def resolve_config(config: ModelConfig | str | Mapping[str, Any]) -> ModelConfig:
    """A preset name (``"tiny"``, ``"paper"``), a mapping of ``ModelConfig`` fields, or a ``ModelConfig``."""
    if isinstance(config, ModelConfig):
        return config
    if isinstance(config, str):
        if config not in PRESETS:
            raise ValueError(f"config: expected one of {sorted(PRESETS)}, got {config!r}")
        return PRESETS[config]
    names = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(config) - names)
    if unknown:
        raise ValueError(f"config: unknown ModelConfig fields {unknown}; known: {sorted(names)}")
    return ModelConfig(**dict(config))


# ---------------------------------------------------------------- the parts' factories (torch imported on call)
def clm_lane_prior(c: ModelConfig, prior_seed: int) -> nn.Module:
    """CLM's learned coarse lane prior (paper Sec. III-B); ``prior_seed`` is not used."""
    from lfp_lightning.model import CLMLanePrior

    return CLMLanePrior(c.embed_dim, c.num_views, c.num_lanes, c.points_per_lane, pool_size=c.prior_pool_size)


def random_lane_prior(c: ModelConfig, prior_seed: int) -> nn.Module:
    """Ablation A: fixed random lane priors drawn with ``prior_seed``, independent of the images."""
    from lfp_lightning.model import RandomLanePrior

    return RandomLanePrior(seed=prior_seed)


def condition_token(c: ModelConfig) -> nn.Module:
    """The driving-condition token: target point and ego speed, or the target point only (``ego_speed_input``)."""
    from lfp_lightning.model import TargetPointCondition, TargetSpeedCondition

    return (TargetSpeedCondition if c.ego_speed_input else TargetPointCondition)(c.embed_dim)


def lfe_branch(c: ModelConfig) -> LidarBranch:
    """LFE: pillars, lane-level sampling, pillar encoder and LiDAR block (paper Sec. III-C)."""
    from lfp_lightning.model import LidarBranch

    return LidarBranch(
        embed_dim=c.embed_dim,
        num_layers=c.num_layers,
        num_heads=c.num_heads,
        dropout=c.dropout,
        pillar_channels=c.pillar_channels,
        max_points_per_pillar=c.max_points_per_pillar,
        pillar_size=c.pillar_size,
    )


def lfp_fusion(c: ModelConfig) -> QueryFeatureFusion:
    """CQF: query and feature weights from the lane prior's weight (paper Sec. III-D)."""
    from lfp_lightning.model import LFPFusion

    return LFPFusion()


def equal_fusion(c: ModelConfig) -> QueryFeatureFusion:
    """Ablation B: LiDAR query only and equal-weight feature fusion."""
    from lfp_lightning.model import EqualFusion

    return EqualFusion()


def camera_only_fusion(c: ModelConfig) -> QueryFeatureFusion:
    """Ablation C: image features only (no LiDAR branch is built)."""
    from lfp_lightning.model import CameraOnlyFusion

    return CameraOnlyFusion()


def lfp_heads(c: ModelConfig) -> LFPHeads:
    """The lane, attribute, speed and signal heads (paper Sec. III-E)."""
    from lfp_lightning.model import LFPHeads

    return LFPHeads(c.embed_dim, c.num_lanes, c.points_per_lane)


# ---------------------------------------------------------------- variants and their registry
@dataclass(frozen=True)
class Variant:
    """One named set of components; the defaults are the full LFP's (variant D).

    Args:
        keeps: which of ``PAPER_MODULES`` ("CLM", "CQF", "LFE") the variant keeps: Table V's ✓ marks.
        summary: one line saying what it changes (for readers of the registry).
        lane_prior: ``(config, prior_seed) -> module``, the image branch's lane prior.
        condition: ``config -> module``, the driving-condition token.
        lidar_branch: ``config -> LidarBranch``, or ``None`` for a camera-only network.
        fusion: ``config -> QueryFeatureFusion``, the query/feature fusion.
        heads: ``config -> LFPHeads``, the output heads.
    """

    keeps: AbstractSet[str]
    summary: str = ""
    lane_prior: Callable[[ModelConfig, int], nn.Module] = clm_lane_prior
    condition: Callable[[ModelConfig], nn.Module] = condition_token
    lidar_branch: Callable[[ModelConfig], LidarBranch] | None = lfe_branch
    fusion: Callable[[ModelConfig], QueryFeatureFusion] = lfp_fusion
    heads: Callable[[ModelConfig], LFPHeads] = lfp_heads

    def __post_init__(self) -> None:
        keeps = frozenset(self.keeps)
        unknown = sorted(keeps - set(PAPER_MODULES))
        if unknown:
            raise ValueError(f"Variant.keeps: expected a subset of {list(PAPER_MODULES)}, got unknown {unknown}")
        object.__setattr__(self, "keeps", keeps)

    def build(self, config: ModelConfig | str | Mapping[str, Any] = "tiny", prior_seed: int = 0) -> LFPNet:
        """The ``LFPNet`` of these components with the sizes of ``config``.

        The parts are made in a fixed order (lane prior, condition, image branch, LiDAR branch, fusion, heads),
        so a seeded build gives the same weights every time.
        """
        from lfp_lightning.model import ImageBranch, LFPNet

        c = resolve_config(config)
        image = ImageBranch(
            backbone=c.backbone,
            backbone_weights=c.backbone_weights,
            backbone_stages=c.backbone_stages,
            num_views=c.num_views,
            embed_dim=c.embed_dim,
            num_lanes=c.num_lanes,
            points_per_lane=c.points_per_lane,
            num_layers=c.num_layers,
            num_heads=c.num_heads,
            dropout=c.dropout,
            lane_prior=self.lane_prior(c, prior_seed),
            condition=self.condition(c),
        )
        lidar = None if self.lidar_branch is None else self.lidar_branch(c)
        return LFPNet(image, lidar, self.fusion(c), self.heads(c))


class EntryPointLike(Protocol):
    """What the registry reads of an ``importlib.metadata.EntryPoint``."""

    name: str

    def load(self) -> Any: ...


def installed_entry_points() -> Iterable[EntryPointLike]:
    """The installed packages' entries in the ``lfp_lightning.variants`` group."""
    return importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)


class VariantRegistry(Mapping[str, Variant]):
    """Variants by name, in registration order; read it as a mapping (``"D" in VARIANTS``, ``list(VARIANTS)``).

    Args:
        variants: the variants it starts with.
        entry_points: where installed packages' variants come from, read on first use (``None``: nowhere).
    """

    def __init__(
        self,
        variants: Mapping[str, Variant] | None = None,
        entry_points: Callable[[], Iterable[EntryPointLike]] | None = installed_entry_points,
    ) -> None:
        self._variants: dict[str, Variant] = {}
        self._entry_points = entry_points
        for name, variant in (variants or {}).items():
            self._add(name, variant)

    def register(self, name: str, variant: Variant) -> Variant:
        """Add ``variant`` as ``name``; ``ValueError`` if the name is taken or not a plain name."""
        self._load_entry_points()
        return self._add(name, variant)

    def unregister(self, name: str) -> Variant:
        """Remove variant ``name`` and return it."""
        self._load_entry_points()
        if name not in self._variants:
            raise ValueError(f"variant: {name!r} is not registered; registered: {list(self._variants)}")
        return self._variants.pop(name)

    def get_variant(self, name: str) -> Variant:
        """Variant ``name``; ``ValueError`` naming the registered ones otherwise."""
        self._load_entry_points()
        if name not in self._variants:
            raise ValueError(f"variant: expected one of {list(self._variants)}, got {name!r}")
        return self._variants[name]

    def __getitem__(self, name: str) -> Variant:
        self._load_entry_points()
        return self._variants[name]

    def __iter__(self) -> Iterator[str]:
        self._load_entry_points()
        return iter(list(self._variants))

    def __len__(self) -> int:
        self._load_entry_points()
        return len(self._variants)

    def __repr__(self) -> str:
        return f"VariantRegistry({list(self)})"

    def _add(self, name: str, variant: Variant, what: str | None = None) -> Variant:
        """Add one variant; ``what`` names it in errors (default ``variant 'name'``)."""
        what = what or f"variant {name!r}"
        if not isinstance(variant, Variant):
            raise ValueError(f"{what}: expected a lfp_lightning.variants.Variant, got {type(variant)}")
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise ValueError(f"{what}: a name is 1-64 letters, digits, '_' or '-' (not first)")
        if name in self._variants and self._variants[name] is not variant:
            raise ValueError(f"{what}: already registered (unregister it first)")
        self._variants[name] = variant
        return variant

    def _load_entry_points(self) -> None:
        """Add the installed packages' variants, once (a plugin's module may itself read the registry)."""
        source, self._entry_points = self._entry_points, None
        for entry in source() if source is not None else ():
            what = f"entry point {ENTRY_POINT_GROUP}:{entry.name}"
            try:
                variant = entry.load()
            except Exception as err:  # a broken plugin: one line naming it, the cause chained
                raise ValueError(f"{what}: could not be loaded ({type(err).__name__}: {err})") from err
            self._add(entry.name, variant, what)


VARIANTS = VariantRegistry(
    {
        "A": Variant(frozenset({"CQF", "LFE"}), "random lane priors", lane_prior=random_lane_prior),
        "B": Variant(frozenset({"CLM", "LFE"}), "equal-weight fusion", fusion=equal_fusion),
        "C": Variant(frozenset({"CLM", "CQF"}), "camera only", lidar_branch=None, fusion=camera_only_fusion),
        "D": Variant(frozenset(PAPER_MODULES), "the full LFP"),
    }
)


def register(name: str, variant: Variant) -> Variant:
    """Add ``variant`` to ``VARIANTS`` as ``name`` (the sweeps, quickstart and CLI then offer it)."""
    return VARIANTS.register(name, variant)


def unregister(name: str) -> Variant:
    """Remove variant ``name`` from ``VARIANTS`` and return it."""
    return VARIANTS.unregister(name)


def get_variant(variant: str | Variant) -> Variant:
    """A registered variant by name, or ``variant`` itself when it is a ``Variant``."""
    return variant if isinstance(variant, Variant) else VARIANTS.get_variant(variant)


def build(
    variant: str | Variant, config: ModelConfig | str | Mapping[str, Any] = "tiny", prior_seed: int = 0
) -> LFPNet:
    """``LFPNet`` of ``variant`` (a name in ``VARIANTS`` or a ``Variant``) with the sizes of ``config``."""
    return get_variant(variant).build(config, prior_seed)
