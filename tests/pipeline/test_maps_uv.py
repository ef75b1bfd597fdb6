"""pipeline.maps.uv: fine-corner barycentrics follow the upsampler's own face order; UV range check."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def mod(extension):
    from complex_wrinkle_fields.pipeline.maps import uv

    return uv


def _linear_subdivision(V, F, levels):
    """Positions of the fine vertices by *midpoint* subdivision, with the upsampler's own topology
    steps (``loop_stencils.fine_faces`` and the lexicographic edge order of new vertices)."""
    from complex_wrinkle_fields.solver.loop_stencils import fine_faces
    from complex_wrinkle_fields.solver.mesh import TriMesh

    X, faces = np.asarray(V, float), np.asarray(F)
    for _ in range(levels):
        m = TriMesh(X, faces)
        X = np.concatenate([X, 0.5 * (X[m.E[:, 0]] + X[m.E[:, 1]])])  # new vertex nV + e: midpoint of edge e
        faces = fine_faces(m)
    return X, faces


@pytest.mark.parametrize("levels", [0, 1, 2, 3])
def test_fine_barycentrics_match_the_upsampler_faces(mod, levels):
    from complex_wrinkle_fields.solver import Upsampler
    from complex_wrinkle_fields.solver.mesh import icosahedron

    V, F = icosahedron()
    up = Upsampler(V, F, levels)
    X, faces = _linear_subdivision(V, F, levels)
    np.testing.assert_array_equal(faces, up.faces)  # the same fine topology as the real upsampler
    B = mod.fine_barycentrics(levels)
    assert B.shape == (4**levels, 3, 3)
    np.testing.assert_allclose(B.sum(axis=2), 1.0)
    want = X[up.faces].reshape(F.shape[0], 4**levels, 3, 3)  # corner positions, per base face
    got = np.einsum("jck,fkd->fjcd", B, V[F])
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_fine_corner_uvs_split_at_seams(mod):
    # two triangles sharing an edge, whose UVs are apart: the fine corners on the shared edge get
    # each side's own UV, and the fine UV triangles tile each base UV triangle
    uv = np.array([[[0.0, 0.0], [0.4, 0.0], [0.0, 0.4]], [[0.6, 0.6], [1.0, 0.6], [0.6, 1.0]]])
    fuv = mod.fine_corner_uvs(uv, 2)
    assert fuv.shape == (32, 3, 2)
    assert (fuv[:16].max(axis=(0, 1)) <= 0.4 + 1e-12).all() and (fuv[16:].min(axis=(0, 1)) >= 0.6 - 1e-12).all()

    def area(t):
        a, b = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        return 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])

    np.testing.assert_allclose(area(fuv[:16]).sum(), area(uv[:1]).sum())
    np.testing.assert_allclose(area(fuv[:16]), area(uv[:1])[0] / 16)


def test_uvs_outside_the_unit_square_are_refused_naming_the_share(mod):
    from complex_wrinkle_fields.pipeline.errors import MeshError

    inside = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    mod.check_uv_range(inside)  # no error
    half_out = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], [[1.0, 0.0], [2.0, 0.0], [2.0, 1.0]]])
    with pytest.raises(MeshError, match=r"UVs outside 0\.\.1 .*50\.0% of its texels") as exc:
        mod.check_uv_range(half_out, "UV map 'UVMap'")
    assert "UDIM" in str(exc.value) and "'UVMap'" in str(exc.value)
    with pytest.raises(MeshError, match="NaN"):
        mod.fine_corner_uvs(np.full((1, 3, 2), np.nan), 1)


def test_uvs_within_half_a_texel_of_the_edge_are_on_it(mod):
    """Blender's unwraps put seams at 1 + 1.2e-7 (float32): no texel centre lies outside, nothing
    is refused; half a texel of the map's resolution or more beyond the edge is."""
    from complex_wrinkle_fields.pipeline.errors import MeshError

    def tri(u):
        return np.array([[[0.0, 0.0], [u, 0.0], [0.0, 1.0]]])

    mod.check_uv_range(tri(1.0 + 1.2e-7), resolution=16384)
    mod.check_uv_range(tri(1.0 + 0.49 / 2048), resolution=2048)
    mod.check_uv_range(tri(1.0) - 0.49 / 2048, resolution=2048)
    for u, res in ((1.0 + 0.51 / 2048, 2048), (1.0 + 0.49 / 2048, 4096)):
        with pytest.raises(MeshError, match=r"UVs outside 0\.\.1"):
            mod.check_uv_range(tri(u), resolution=res)
