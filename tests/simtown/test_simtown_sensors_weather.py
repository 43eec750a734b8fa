"""Weather presets: the 13 CARLA names plus night, validation, and what each knob does to the light."""

from __future__ import annotations

import numpy as np
import pytest

from lfp_lightning.simtown.weather import CARLA_WEATHERS, WEATHERS, Weather, weather_by_name

CARLA_NAMES = {
    "ClearNoon", "CloudyNoon", "WetNoon", "WetCloudyNoon", "MidRainyNoon", "HardRainNoon", "SoftRainNoon",
    "ClearSunset", "CloudySunset", "WetSunset", "WetCloudySunset", "MidRainSunset", "HardRainSunset",
}  # fmt: skip


def test_presets_are_carlas_thirteen_plus_night() -> None:
    assert set(CARLA_WEATHERS) == CARLA_NAMES and len(CARLA_WEATHERS) == 13
    assert set(WEATHERS) == CARLA_NAMES | {"ClearNight"}
    assert WEATHERS["ClearNight"].is_night and WEATHERS["ClearNight"].lamps_on
    assert not any(WEATHERS[name].is_night for name in CARLA_NAMES)


def test_knobs_move_the_light_the_right_way() -> None:
    noon, sunset, cloudy = WEATHERS["ClearNoon"], WEATHERS["ClearSunset"], WEATHERS["CloudyNoon"]
    np.testing.assert_allclose(np.linalg.norm(noon.sun_direction()), 1.0)
    assert noon.sun_direction()[2] > sunset.sun_direction()[2] > 0
    assert sum(cloudy.sun_intensity()) < sum(noon.sun_intensity())  # clouds dim the sun ...
    assert sum(cloudy.ambient()) > sum(noon.ambient())  # ... and brighten the sky light
    assert sum(WEATHERS["ClearNight"].sun_intensity()) == 0.0
    assert WEATHERS["HardRainNoon"].rain > WEATHERS["MidRainyNoon"].rain > WEATHERS["SoftRainNoon"].rain > 0
    assert WEATHERS["HardRainSunset"].fog_density > 0 and noon.fog_density == 0


@pytest.mark.parametrize(
    ("changes", "field"),
    [({"rain": 1.5}, "rain"), ({"cloudiness": -0.1}, "cloudiness"), ({"fog_density": -1.0}, "fog_density"),
     ({"sun_color": (1.0, 2.0, 0.0)}, "sun_color")],
)  # fmt: skip
def test_bad_values_name_the_field(changes: dict, field: str) -> None:
    base = dict(name="x", sun_altitude_deg=10.0, sun_azimuth_deg=0.0, sun_color=(1, 1, 1), ambient_color=(0.3,) * 3,
                sky_zenith=(0.2, 0.3, 0.8), sky_horizon=(0.7, 0.8, 0.9))  # fmt: skip
    with pytest.raises(ValueError, match=field):
        Weather(**{**base, **changes})


def test_unknown_name_lists_the_presets() -> None:
    with pytest.raises(ValueError, match="ClearNoon"):
        weather_by_name("Sandstorm")
    assert weather_by_name("WetSunset") is WEATHERS["WetSunset"]
