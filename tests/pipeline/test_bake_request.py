"""The bake request (``pipeline/bake_request.py``), without bpy: defaults from ``pipeline.settings``,
every field refused with a message naming it, the round trip through a farm job's ``job.json``,
and a malformed or changed ``job.json`` refused naming the field (issue 22)."""

from __future__ import annotations

import json
import math
import types
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import bare_module, grid, plane_wave_segments


@pytest.fixture(scope="module")
def m():
    """The bpy-free modules a request goes through, from the source tree (no bpy)."""
    names = ("bake_request", "settings", "chunks", "errors", "timeline")
    return types.SimpleNamespace(**{k: bare_module(f"pipeline.{k}") for k in names})


MAP_FIELDS = ("resolution", "maps", "uv_map", "margin", "normal_convention", "normal_depth", "height_precision",
              "use_maps")


def test_defaults_come_from_the_settings(m):
    r = m.bake_request.BakeRequest()
    fields = m.bake_request.field_names()
    assert fields == ("mode", "levels", "frames", "out", "scale", "workers", "offset_only", "chunk_frames",
                      "allow_provisional", "hide_source", *MAP_FIELDS)
    for name in fields:
        if name in ("frames", "uv_map"):
            assert getattr(r, name) is None  # the keyframe range; the active UV map
            continue
        s = m.bake_request.setting_of(name)
        assert getattr(r, name) == s.default and s.check(s.default) == s.default, name
    assert m.bake_request.MODES == ("PC2", "SHAPE_KEYS", "MAPS") == m.settings.choice_ids(m.settings.SETTINGS["mode"])
    assert m.bake_request.field_names("SHAPE_KEYS") == tuple(f for f in fields if f not in ("out", "chunk_frames",
                                                                                             *MAP_FIELDS))
    assert m.bake_request.field_names("MAPS") == tuple(f for f in fields if f not in ("offset_only", "hide_source"))
    assert m.bake_request.field_names("PC2") == tuple(f for f in fields if f not in MAP_FIELDS)
    # the maps' folder has its own default: out left out is //cwf_maps for maps, //cwf_cache for PC2
    maps = m.bake_request.BakeRequest(mode="MAPS")
    assert (maps.out, r.out) == (m.settings.default("maps_out"), m.settings.default("out")) == ("//cwf_maps", "//cwf_cache")
    assert m.bake_request.BakeRequest(mode="MAPS", out=None) == maps and maps.uses("resolution") and not r.uses("maps")
    spec = maps.map_spec()
    assert (spec.resolution, spec.maps, spec.uv_map, spec.margin, spec.normal_depth) == (2048, ("height", "normal"),
                                                                                          None, 16, 8)
    with pytest.raises(m.errors.BakeSettingError, match="a PC2 bake has no wrinkle maps"):
        r.map_spec()
    with pytest.raises(AttributeError):
        r.levels = 3  # frozen


BAD = [
    ("mode", "ALEMBIC", r"Unknown bake mode 'ALEMBIC': Bake To \(mode\) must be one of PC2, SHAPE_KEYS, MAPS"),
    ("mode", 2, r"Bake To \(mode\) must be one of PC2, SHAPE_KEYS, MAPS, got 2"),
    ("levels", 7, r"Levels \(levels\) must be an integer in 0..6, got 7"),
    ("levels", 1.5, r"Levels \(levels\) must be an integer in 0..6, got 1.5"),
    ("levels", "2", r"Levels \(levels\) must be an integer in 0..6, got '2'"),
    ("frames", (1.5, 10), r"frames must be \(first, last\) scene frames, each an integer in -1048574..1048574, "
                          r"got \(1.5, 10\)"),
    ("frames", (10, 1), r"frames must be \(first, last\) with first <= last, got \(10, 1\)"),
    ("frames", (1, 2, 3), r"frames must be \(first, last\) scene frames.*got \(1, 2, 3\)"),
    ("frames", "1-10", r"frames must be \(first, last\) scene frames.*got '1-10'"),
    ("frames", (1, 2_000_000), r"frames must be .*-1048574..1048574, got \(1, 2000000\)"),
    ("out", "", r"Cache Folder \(out\) must be a non-empty text, got ''"),
    ("out", 3, r"Cache Folder \(out\) must be a non-empty text, got 3"),
    ("scale", math.nan, r"Wrinkle Scale \(scale\) must be a finite number >= 0, got nan"),
    ("scale", -1.0, r"Wrinkle Scale \(scale\) must be a finite number >= 0, got -1.0"),
    ("workers", 0, r"Workers \(workers\) must be an integer in 1..256, got 0"),
    ("offset_only", 1, r"Wrinkle Offset Only \(offset_only\) must be True or False, got 1"),
    ("chunk_frames", 0, r"Chunk Frames \(chunk_frames\) must be an integer >= 1, got 0"),
    ("allow_provisional", "yes", r"Bake Provisional \(allow_provisional\) must be True or False, got 'yes'"),
    ("hide_source", None, r"Hide Source \(hide_source\) must be True or False, got None"),
    # the maps' fields (issue 20 item 7), in a MAPS request
    ("resolution", 63, r"^Resolution \(resolution\) must be an integer in 64..16384, got 63$"),
    ("resolution", 16385, r"Resolution \(resolution\) must be an integer in 64..16384, got 16385"),
    ("resolution", 2048.5, r"Resolution \(resolution\) must be an integer in 64..16384, got 2048.5"),
    ("resolution", "2048", r"Resolution \(resolution\) must be an integer in 64..16384, got '2048'"),
    ("maps", ("height", "roughness"), r"Maps \(maps\) must be one or more of height, normal, got 'roughness'"),
    ("maps", "", r"Maps \(maps\) must be one or more of height, normal, got ''"),
    ("maps", "height,height", r"Maps \(maps\) must be one or more of height, normal, each once, got \['height', 'height'\]"),
    ("uv_map", 3, r"UV Map \(uv_map\) must be a UV map's name or None \(the active one\), got 3"),
    ("margin", -1, r"^Margin \(margin\) must be an integer >= 0, got -1$"),
    ("normal_convention", "VULKAN", r"Normal Convention \(normal_convention\) must be one of OPENGL, DIRECTX, got 'VULKAN'"),
    ("normal_depth", 12, r"Normal Bit Depth \(normal_depth\) must be one of 8, 16, got 12"),
    ("height_precision", "DOUBLE", r"Height Precision \(height_precision\) must be one of HALF, FULL, got 'DOUBLE'"),
    ("use_maps", "yes", r"Use Wrinkle Maps \(use_maps\) must be True or False, got 'yes'"),
]


def test_every_field_is_refused_with_a_message_naming_it(m):
    assert {name for name, _, _ in BAD} == set(m.bake_request.field_names())  # every field has a case
    for name, value, message in BAD:
        mode = {"mode": "MAPS"} if name in MAP_FIELDS else {}
        with pytest.raises(m.errors.BakeSettingError, match=message):
            m.bake_request.BakeRequest(**mode, **{name: value})
    # a setting error and a bake error at once, so callers catching either see it
    assert issubclass(m.errors.BakeSettingError, m.errors.SettingError)
    assert issubclass(m.errors.BakeSettingError, m.errors.BakeError)
    with pytest.raises(m.errors.BakeSettingError, match=r"unknown bake setting\(s\) 'levles' \(the settings: mode, "):
        m.bake_request.build(levles=3)


def test_values_are_normalised_not_truncated(m):
    R = m.bake_request.BakeRequest
    r = R(mode="shape_keys", levels=np.int64(1), frames=np.array([3, 7]), scale=np.float32(0.5))
    assert (r.mode, r.levels, r.frames, r.scale) == ("SHAPE_KEYS", 1, (3, 7), 0.5)
    assert type(r.levels) is int and all(type(f) is int for f in r.frames)
    assert R(frames=(1.0, 10.0)).frames == (1, 10)  # whole numbers are integers; 1.5 is refused (above)
    assert R(out=Path("/tmp/cache")).out == "/tmp/cache"


def test_a_field_the_mode_does_not_use_is_refused_unless_left_alone(m):
    R = m.bake_request.BakeRequest
    with pytest.raises(m.errors.BakeSettingError,
                       match=r"Cache Folder \(out\) is used by PC2, MAPS bakes only, not by a SHAPE_KEYS bake: leave it out"):
        R(mode="SHAPE_KEYS", out="/somewhere")
    with pytest.raises(m.errors.BakeSettingError, match=r"Chunk Frames \(chunk_frames\) is used by PC2, MAPS bakes only"):
        R(mode="SHAPE_KEYS", chunk_frames=3)
    # left at its default, or empty (a UI without the setting): stored as the default
    assert R(mode="SHAPE_KEYS", out="") == R(mode="SHAPE_KEYS") == R(mode="SHAPE_KEYS", out="//cwf_cache")
    assert not R(mode="SHAPE_KEYS").uses("out") and R().uses("out") and R(mode="SHAPE_KEYS").uses("levels")
    # the maps' fields on another bake, and the ones a map bake has not
    with pytest.raises(m.errors.BakeSettingError,
                       match=r"^Resolution \(resolution\) is used by MAPS bakes only, not by a PC2 bake: leave it out, got 1024$"):
        R(resolution=1024)
    with pytest.raises(m.errors.BakeSettingError, match=r"Margin \(margin\) is used by MAPS bakes only, not by a SHAPE_KEYS"):
        R(mode="SHAPE_KEYS", margin=4)
    with pytest.raises(m.errors.BakeSettingError, match=r"Hide Source \(hide_source\) is used by PC2, SHAPE_KEYS bakes only, "
                                                        r"not by a MAPS bake"):
        R(mode="MAPS", hide_source=False)  # the maps are on the object itself: nothing to hide
    with pytest.raises(m.errors.BakeSettingError, match=r"Wrinkle Offset Only \(offset_only\) is used by PC2, SHAPE_KEYS"):
        R(mode="MAPS", offset_only=True)
    assert R(maps=("height", "normal"), uv_map="", margin=16) == R()  # at their defaults: fine
    r = R(mode="maps", maps="normal, HEIGHT", uv_map="", resolution=np.int64(512), normal_depth=16, out="/x")
    assert (r.maps, r.uv_map, r.resolution, r.normal_depth, r.out) == (("height", "normal"), None, 512, 16, "/x")
    assert R(mode="MAPS", maps=["normal", "height"]).maps == ("height", "normal")  # in their order


def test_json_round_trip_and_malformed_fields(m):
    R = m.bake_request.BakeRequest
    r = R(mode="PC2", levels=3, frames=(-10, 20), out="/shared/cache", scale=0.5, workers=2, offset_only=True,
          chunk_frames=7, allow_provisional=True, hide_source=False)
    data = json.loads(json.dumps(r.to_json()))  # through JSON text, as job.json holds it
    assert R.from_json(data) == r and data["frames"] == [-10, 20]
    assert r.canonical() == R.from_json(data).canonical() and r.digest() != R().digest()
    assert r.differences(R()) == [n for n in m.bake_request.field_names() if n not in ("mode", *MAP_FIELDS)]
    maps = R(mode="MAPS", levels=3, frames=(1, 9), resolution=512, maps=("normal",), uv_map="Hand", margin=4,
             normal_convention="DIRECTX", normal_depth=16, height_precision="FULL", use_maps=True, chunk_frames=3)
    mdata = json.loads(json.dumps(maps.to_json()))
    assert R.from_json(mdata) == maps and mdata["maps"] == ["normal"] and mdata["out"] == "//cwf_maps"
    where = "bake job file /x/job.json"
    for key, value, message in [
        ("levels", "3", r"^bake job file /x/job.json: Levels \(levels\) must be an integer in 0..6, got '3'$"),
        ("levels", [3], r"Levels \(levels\) must be .*got \(3,\)"),
        ("frames", [1.5, 10], r"frames must be \(first, last\) scene frames.*got \(1.5, 10\)"),
        ("frames", {"a": 1}, r"frames must be \(first, last\) scene frames"),
        ("mode", "pc3", r"Unknown bake mode 'pc3'"),
        ("scale", None, r"Wrinkle Scale \(scale\) must be a finite number >= 0, got None"),
        ("offset_only", "false", r"Wrinkle Offset Only \(offset_only\) must be True or False, got 'false'"),
    ]:
        with pytest.raises(m.errors.BakeSettingError, match=message):
            R.from_json({**data, key: value}, where)
    missing = {k: v for k, v in data.items() if k != "scale"}
    with pytest.raises(m.errors.BakeSettingError, match=r"/x/job.json: the bake request has field\(s\) 'scale' missing"):
        R.from_json(missing, where)
    with pytest.raises(m.errors.BakeSettingError, match=r"has unknown field\(s\) 'levels_' \(its fields: mode, levels"):
        R.from_json({**data, "levels_": 2}, where)
    for bad in (None, [1, 2], "PC2"):
        with pytest.raises(m.errors.BakeSettingError, match=r"must be a JSON object of its fields"):
            R.from_json(bad, where)


def _job(m, folder: Path, **request):
    V, F = grid(5)
    segs = [m.timeline.Segment(a, b, m.timeline.guide_frames(z, om)) for a, b, z, om in plane_wave_segments(V, F, (1, 6))]
    src = m.timeline.SolvedSource(V, F, segs)
    req = m.bake_request.BakeRequest(levels=1, frames=(1, 6), out=str(folder), **request)
    n = m.chunks.fine_vertex_count(V, F, 1)
    return m.chunks.prepare_bake(folder / "A.cwfbake", src, req, target=folder / "A.pc2", n_verts=n), req


def test_the_request_round_trips_through_a_farm_job(m, tmp_path):
    job, req = _job(m, tmp_path, scale=0.5, offset_only=True)
    meta = json.loads((job.path / "job.json").read_text())
    assert meta["request"] == req.to_json() and meta["version"] == 3
    assert m.chunks.BakeJob.open(job.path).request == req
    marker = m.chunks.bake_chunk(job.path, 1, 6)  # the chunk reads the same request
    assert marker["frames"] == [1, 6] and m.chunks.check_bake(m.chunks.BakeJob.open(job.path)) == ([], [])


def test_a_malformed_or_changed_job_json_is_refused_naming_the_field(m, tmp_path):
    job, req = _job(m, tmp_path)
    path = job.path / "job.json"
    good = json.loads(path.read_text())

    def chunk_with(**changes) -> str:
        path.write_text(json.dumps({**good, "request": {**good["request"], **changes}}))
        with pytest.raises(m.errors.BakeError) as exc:
            m.chunks.bake_chunk(job.path, 1, 3)
        return str(exc.value)

    assert f"bake job file {path}: Levels (levels) must be an integer in 0..6, got 'two'" == chunk_with(levels="two")
    assert "frames must be (first, last) scene frames" in chunk_with(frames=[1, 6.5])
    assert "a farm bake is a PC2 or MAPS bake of given frames, got mode 'SHAPE_KEYS'" in chunk_with(
        mode="SHAPE_KEYS", out="", chunk_frames=10)
    # inside its domain but not what was prepared (kept in source.npz, whose hash job.json records)
    msg = chunk_with(scale=2.0, hide_source=False)
    assert msg == (f"the bake request in {path} changed since the bake was prepared (scale is 2.0, was 1.0, "
                   "hide_source is False, was True): prepare it again")
    path.write_text(json.dumps({**good, "request": [1, 2]}))
    with pytest.raises(m.errors.BakeError, match="must be a JSON object of its fields, got \\[1, 2\\]"):
        m.chunks.BakeJob.open(job.path)
    path.write_text(json.dumps([good]))
    with pytest.raises(m.errors.BakeError, match="must hold a JSON object, got a JSON list"):
        m.chunks.BakeJob.open(job.path)
    assert not (job.path / "done").is_dir() or not list((job.path / "done").iterdir())  # no marker for a refusal
    path.write_text(json.dumps(good))
    assert m.chunks.bake_chunk(job.path, 1, 3)["frames"] == [1, 3]  # the prepared request bakes again
