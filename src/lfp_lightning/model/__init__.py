"""The LFP network and its swappable components (paper Sec. III)."""

from lfp_lightning.model.condition import TargetPointCondition, TargetSpeedCondition
from lfp_lightning.model.fusion import CameraOnlyFusion, EqualFusion, LFPFusion, QueryFeatureFusion
from lfp_lightning.model.heads import LFPHeads
from lfp_lightning.model.image_branch import ImageBranch, ImageFeatures, ResNetBackbone, sinusoidal_encoding_2d
from lfp_lightning.model.lane_sampling import LanePillars, sample_lane_pillars
from lfp_lightning.model.lidar_branch import LaneLidarFeatures, LidarBranch
from lfp_lightning.model.net import LFPNet
from lfp_lightning.model.pillar_encoder import PFNLayer, PillarVFE, pillar_point_features
from lfp_lightning.model.pillars import PillarGrid, Pillars, pillarize
from lfp_lightning.model.priors import BEV_MAX, BEV_MIN, CLMLanePrior, RandomLanePrior
from lfp_lightning.model.recording import RecordsInitArgs, component_config
from lfp_lightning.model.signal_camera import SignalCameraHead

__all__ = [
    "BEV_MAX",
    "BEV_MIN",
    "CLMLanePrior",
    "CameraOnlyFusion",
    "EqualFusion",
    "ImageBranch",
    "ImageFeatures",
    "LFPFusion",
    "LFPHeads",
    "LFPNet",
    "LaneLidarFeatures",
    "LanePillars",
    "LidarBranch",
    "PFNLayer",
    "PillarGrid",
    "PillarVFE",
    "Pillars",
    "QueryFeatureFusion",
    "RandomLanePrior",
    "RecordsInitArgs",
    "ResNetBackbone",
    "SignalCameraHead",
    "TargetPointCondition",
    "TargetSpeedCondition",
    "component_config",
    "pillar_point_features",
    "pillarize",
    "sample_lane_pillars",
    "sinusoidal_encoding_2d",
]
