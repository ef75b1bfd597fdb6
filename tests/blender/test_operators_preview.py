"""``operators.preview``: Update Preview (its report: what, the levels, vertices, singular faces),
Remove Preview (the object and its mesh go, the wrinkle data stays) and Visualise (the colour shown,
the singular faces counted)."""

from __future__ import annotations

import pytest
from workflow_helpers import author, cwf_snapshot, quad_sphere


@pytest.fixture
def obj(factory_scene, registered_extension):
    bpy = factory_scene
    obj = quad_sphere(bpy)
    author(bpy, obj)
    return obj


def test_update_reports_what_it_shows(factory_scene, obj, capfd):
    bpy = factory_scene
    capfd.readouterr()
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    out = capfd.readouterr().out
    prev = obj.cwf.preview_object
    assert prev is not None and f"{len(prev.data.vertices):,} vertices" in out and "singular faces" in out
    assert "Preview: " in out and (" 1 level," in out or " levels," in out)


def test_remove_deletes_the_object_and_its_mesh_only(factory_scene, obj):
    bpy = factory_scene
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    prev, mesh = obj.cwf.preview_object.name, obj.cwf.preview_object.data.name
    before = cwf_snapshot(bpy, obj.name)
    assert bpy.ops.cwf.preview_remove() == {"FINISHED"}
    assert prev not in bpy.data.objects and mesh not in bpy.data.meshes and obj.cwf.preview_object is None
    after = cwf_snapshot(bpy, obj.name)
    assert after["keyframes"] == before["keyframes"] and after["attrs"].keys() == before["attrs"].keys()
    with pytest.raises(RuntimeError, match="The active object has no wrinkle preview"):
        bpy.ops.cwf.preview_remove()


def test_visualise_sets_the_colour_and_counts_singularities(factory_scene, obj, capfd):
    bpy = factory_scene
    assert bpy.ops.cwf.visualize(kind="cwf_amplitude") == {"FINISHED"}
    prev = obj.cwf.preview_object
    assert obj.cwf.preview_color == "cwf_amplitude" and prev.data.color_attributes.active_color.name == "cwf_amplitude"
    capfd.readouterr()
    assert bpy.ops.cwf.visualize(kind="cwf_singularities") == {"FINISHED"}
    assert "faces with a phase singularity" in capfd.readouterr().out
    assert obj.cwf.preview_color == "cwf_singularities"
