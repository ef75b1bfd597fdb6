"""pipeline.maps.spec: MapSpec validates every field with a message naming setting, value and domain."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def spec(extension):
    from complex_wrinkle_fields.pipeline.maps import spec

    return spec


def test_defaults_and_normalised_fields(spec):
    s = spec.MapSpec()
    assert (s.resolution, s.maps, s.uv_map, s.margin) == (2048, ("height", "normal"), None, 16)
    assert (s.normal_convention, s.normal_depth, s.height_precision) == ("OPENGL", 8, "HALF")
    s = spec.MapSpec(resolution=512.0, maps="normal, HEIGHT", normal_convention="directx", normal_depth=16,
                     height_precision="full", uv_map="Unwrap")
    assert (s.resolution, s.maps, s.normal_convention, s.height_precision) == (512, ("height", "normal"), "DIRECTX",
                                                                               "FULL")
    assert s.replace(maps=("normal",)).maps == ("normal",)
    assert s.as_dict()["maps"] == ["height", "normal"]
    assert spec.MapSpec(maps="normal, height", uv_map="").maps == ("height", "normal")  # in order; "": the active UV map
    assert spec.MapSpec(uv_map="").uv_map is None
    # every default is the setting's (pipeline/settings.py: one source)
    from complex_wrinkle_fields.pipeline import settings

    d = spec.MapSpec()
    for field, name in (("resolution", "map_resolution"), ("maps", "maps"), ("margin", "map_margin"),
                        ("normal_convention", "normal_convention"), ("normal_depth", "normal_depth"),
                        ("height_precision", "height_precision")):
        assert getattr(d, field) == settings.default(name), field


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"resolution": 63}, r"Resolution \(map_resolution\) must be an integer in 64\.\.16384, got 63"),
        ({"resolution": 16385}, r"map_resolution.*got 16385"),
        ({"resolution": 1024.5}, r"map_resolution.*an integer.*got 1024\.5"),
        ({"resolution": "2048"}, r"map_resolution.*got '2048'"),
        ({"resolution": True}, r"map_resolution"),
        ({"margin": -1}, r"Margin \(map_margin\) must be an integer >= 0, got -1"),
        ({"margin": 2.5}, r"map_margin.*got 2\.5"),
        ({"maps": ("height", "roughness")}, r"Maps \(maps\) must be one or more of height, normal, got 'roughness'"),
        ({"maps": ()}, r"Maps \(maps\) must be one or more of height, normal, got \(\)"),
        ({"maps": ","}, r"Maps \(maps\) must be one or more of height, normal, got ''"),
        ({"maps": "normal,"}, r"Maps \(maps\) must be one or more of height, normal, got ''"),  # not ignored
        ({"maps": "height,height"}, r"Maps \(maps\) must be one or more of height, normal, each once, got \['height', 'height'\]"),
        ({"maps": ("normal", "NORMAL")}, r"maps\) must be one or more of height, normal, each once, got \('normal', 'NORMAL'\)"),
        ({"maps": 3}, r"Maps \(maps\) must be one or more of height, normal, got 3"),
        ({"normal_convention": "VULKAN"}, r"Normal Convention \(normal_convention\) must be one of OPENGL, DIRECTX"),
        ({"normal_depth": 12}, r"normal_depth\) must be one of 8, 16, got 12"),
        ({"normal_depth": "8"}, r"normal_depth.*got '8'"),
        ({"height_precision": "DOUBLE"}, r"height_precision\) must be one of HALF, FULL"),
        ({"uv_map": "  "}, r"UV Map \(uv_map\)"),
        ({"uv_map": 3}, r"UV Map \(uv_map\)"),
    ],
)
def test_bad_values_are_refused_naming_setting_value_and_domain(spec, kwargs, match):
    from complex_wrinkle_fields.pipeline.errors import SettingError

    with pytest.raises(SettingError, match=match):
        spec.MapSpec(**kwargs)
