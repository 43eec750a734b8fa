"""Weather presets of SimTown: sun, sky, fog, rain, wetness and night.

The 13 daytime presets mirror CARLA's ``WeatherParameters`` presets that the
LFP paper trains on (Sec. IV-A, "13 weathers"; ClearNoon ... HardRainSunset),
plus one night preset. A ``Weather`` is plain data; ``CameraRenderer`` turns
it into lights, sky colours, Panda3D fog and seeded image noise.

Units: angles in degrees, colours as linear RGB floats in [0, 1], fog density
in 1/m (exponential fog, transmittance ``exp(-density * distance)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["CARLA_WEATHERS", "WEATHERS", "Weather", "weather_by_name"]

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Weather:
    """Lighting and atmosphere of one frame.

    ``sun_altitude_deg`` above the horizon (negative: below, i.e. night),
    ``sun_azimuth_deg`` CCW from world +x (east). ``cloudiness`` in [0, 1]
    dims the sun and greys the sky; ``rain`` in [0, 1] sets the density of
    rain streaks drawn on the images; ``wetness`` in [0, 1] darkens the road
    (wet asphalt); ``sensor_noise`` is the std of per-pixel Gaussian noise
    in 0..255 units (night cameras are noisier).
    """

    name: str
    sun_altitude_deg: float
    sun_azimuth_deg: float
    sun_color: RGB
    ambient_color: RGB
    sky_zenith: RGB
    sky_horizon: RGB
    cloudiness: float = 0.0
    fog_density: float = 0.0
    fog_color: RGB = (0.7, 0.72, 0.75)
    rain: float = 0.0
    wetness: float = 0.0
    sensor_noise: float = 1.5
    lamps_on: bool = False

    def __post_init__(self) -> None:
        for field_name in ("cloudiness", "rain", "wetness"):
            value = getattr(self, field_name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"Weather {self.name!r}.{field_name}: expected a value in [0, 1], got {value}")
        if self.fog_density < 0.0 or self.sensor_noise < 0.0:
            raise ValueError(
                f"Weather {self.name!r}: fog_density and sensor_noise must be >= 0,"
                f" got {self.fog_density} and {self.sensor_noise}"
            )
        for field_name in ("sun_color", "ambient_color", "sky_zenith", "sky_horizon", "fog_color"):
            color = getattr(self, field_name)
            if len(color) != 3 or not all(0.0 <= c <= 1.0 for c in color):
                raise ValueError(f"Weather {self.name!r}.{field_name}: expected 3 floats in [0, 1], got {color}")

    @property
    def is_night(self) -> bool:
        return self.sun_altitude_deg < 0.0

    def sun_direction(self) -> NDArray[np.float64]:
        """Unit vector ``[3]`` (world frame) pointing from the scene towards the sun."""
        alt, az = math.radians(self.sun_altitude_deg), math.radians(self.sun_azimuth_deg)
        return np.array([math.cos(alt) * math.cos(az), math.cos(alt) * math.sin(az), math.sin(alt)])

    def ambient(self) -> RGB:
        """Sky light: the ambient colour, brighter under clouds (diffuse light replaces the direct sun)."""
        boost = 1.0 + 0.45 * self.cloudiness
        return (
            min(1.0, self.ambient_color[0] * boost),
            min(1.0, self.ambient_color[1] * boost),
            min(1.0, self.ambient_color[2] * boost),
        )

    def sun_intensity(self) -> RGB:
        """Direct-sun colour after clouds and the sun's height (0 below the horizon)."""
        height = max(0.0, math.sin(math.radians(self.sun_altitude_deg)))
        scale = (1.0 - 0.75 * self.cloudiness) * min(1.0, 0.35 + 1.3 * height) if height > 0 else 0.0
        return (self.sun_color[0] * scale, self.sun_color[1] * scale, self.sun_color[2] * scale)


_NOON_SKY = ((0.30, 0.50, 0.85), (0.70, 0.80, 0.92))
_CLOUDY_SKY = ((0.55, 0.58, 0.62), (0.75, 0.77, 0.80))
_RAIN_SKY = ((0.38, 0.40, 0.44), (0.58, 0.60, 0.63))
_SUNSET_SKY = ((0.25, 0.30, 0.55), (0.95, 0.60, 0.35))
_CLOUDY_SUNSET_SKY = ((0.40, 0.38, 0.45), (0.80, 0.60, 0.48))
_RAIN_SUNSET_SKY = ((0.30, 0.28, 0.34), (0.58, 0.46, 0.40))
_NOON_SUN, _SUNSET_SUN = (0.68, 0.66, 0.61), (1.0, 0.62, 0.35)


def _noon(name: str, sky: tuple[RGB, RGB], **kwargs: float) -> Weather:
    return Weather(name, 65.0, 135.0, _NOON_SUN, (0.42, 0.44, 0.48), sky[0], sky[1], **kwargs)  # type: ignore[arg-type]


def _sunset(name: str, sky: tuple[RGB, RGB], **kwargs: float) -> Weather:
    return Weather(name, 8.0, 200.0, _SUNSET_SUN, (0.46, 0.41, 0.42), sky[0], sky[1], **kwargs)  # type: ignore[arg-type]


_PRESETS = (
    _noon("ClearNoon", _NOON_SKY),
    _noon("CloudyNoon", _CLOUDY_SKY, cloudiness=0.8),
    _noon("WetNoon", _NOON_SKY, wetness=0.6),
    _noon("WetCloudyNoon", _CLOUDY_SKY, cloudiness=0.8, wetness=0.6),
    _noon("MidRainyNoon", _RAIN_SKY, cloudiness=0.9, rain=0.5, wetness=0.8, fog_density=0.006),
    _noon("HardRainNoon", _RAIN_SKY, cloudiness=1.0, rain=1.0, wetness=1.0, fog_density=0.012),
    _noon("SoftRainNoon", _RAIN_SKY, cloudiness=0.7, rain=0.25, wetness=0.5, fog_density=0.003),
    _sunset("ClearSunset", _SUNSET_SKY),
    _sunset("CloudySunset", _CLOUDY_SUNSET_SKY, cloudiness=0.8),
    _sunset("WetSunset", _SUNSET_SKY, wetness=0.6),
    _sunset("WetCloudySunset", _CLOUDY_SUNSET_SKY, cloudiness=0.8, wetness=0.6),
    _sunset("MidRainSunset", _RAIN_SUNSET_SKY, cloudiness=0.9, rain=0.5, wetness=0.8, fog_density=0.006),
    _sunset("HardRainSunset", _RAIN_SUNSET_SKY, cloudiness=1.0, rain=1.0, wetness=1.0, fog_density=0.012),
    Weather(
        "ClearNight",
        -20.0,
        0.0,
        (0.0, 0.0, 0.0),
        (0.10, 0.11, 0.15),
        (0.01, 0.015, 0.04),
        (0.05, 0.06, 0.10),
        fog_color=(0.05, 0.06, 0.09),
        sensor_noise=5.0,
        lamps_on=True,
    ),
)

WEATHERS: dict[str, Weather] = {w.name: w for w in _PRESETS}
"""The 13 CARLA-like presets (Sec. IV-A of the paper) plus ``ClearNight``, by name."""

CARLA_WEATHERS: tuple[str, ...] = tuple(w.name for w in _PRESETS if not w.is_night)
"""The 13 presets named after CARLA's, the set the paper trains with (no night)."""


def weather_by_name(name: str) -> Weather:
    """The preset called ``name``; ``ValueError`` listing the known names otherwise."""
    if name not in WEATHERS:
        raise ValueError(f"weather: unknown preset {name!r}; known: {', '.join(WEATHERS)}")
    return WEATHERS[name]
