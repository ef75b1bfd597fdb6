"""pipeline.maps.tangent: the inverse of the renderer's [T B N] frame, interpolated at fine corners."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def tan(extension):
    from complex_wrinkle_fields.pipeline.maps import tangent

    return tangent


def _random_frames(rng, nF):
    N = rng.normal(size=(nF, 3, 3))
    N /= np.linalg.norm(N, axis=-1, keepdims=True)
    T = rng.normal(size=(nF, 3, 3))
    T -= np.einsum("fcd,fcd->fc", T, N)[..., None] * N  # MikkTSpace tangents are orthogonal to N at corners
    T /= np.linalg.norm(T, axis=-1, keepdims=True)
    sign = np.where(rng.random((nF, 1)) < 0.5, -1.0, 1.0).repeat(3, axis=1)
    return T, sign, N


def test_the_inverse_undoes_what_the_normal_map_node_does(tan, rng=np.random.default_rng(5)):
    T, s, N = _random_frames(rng, 7)
    frames = tan.CornerFrames(T, s, N)
    inv = tan.fine_inverse_frames(frames, 0)
    assert inv.shape == (21, 3, 3) and inv.dtype == np.float32
    # a tangent-space value (x, y, z): the node shades with normalize(x T + y B + z N), B = s N x T
    ts = rng.normal(size=(21, 3))
    t, n = T.reshape(-1, 3), N.reshape(-1, 3)
    b = s.reshape(-1, 1) * np.cross(n, t)
    world = ts[:, :1] * t + ts[:, 1:2] * b + ts[:, 2:] * n
    back = tan.to_tangent_space(inv, world)
    np.testing.assert_allclose(back, ts, atol=1e-4)


def test_fine_corners_get_the_frame_interpolated_at_their_barycentrics(tan, rng=np.random.default_rng(6)):
    from complex_wrinkle_fields.pipeline.maps.uv import fine_barycentrics

    T, s, N = _random_frames(rng, 3)
    inv = tan.fine_inverse_frames(tan.CornerFrames(T, s, N), 2).reshape(3, 16, 3, 3, 3)
    B = fine_barycentrics(2)
    f, j, c = 1, 9, 2
    t = B[j, c] @ T[f]
    n = B[j, c] @ N[f]
    t, n = t / np.linalg.norm(t), n / np.linalg.norm(n)
    M = np.stack([t, s[f, 0] * np.cross(n, t), n], axis=1)
    np.testing.assert_allclose(inv[f, j, c], np.linalg.inv(M), atol=1e-4)


def test_flat_plane_is_the_identity_and_degenerate_frames_give_the_flat_normal(tan):
    nF = 2
    T = np.tile([1.0, 0, 0], (nF, 3, 1))
    N = np.tile([0, 0, 1.0], (nF, 3, 1))
    T[1] = 0.0  # no tangent: a UV triangle of zero area
    inv = tan.fine_inverse_frames(tan.CornerFrames(T, np.ones((nF, 3)), N), 1)
    np.testing.assert_allclose(inv[:12], np.tile(np.eye(3), (12, 1, 1)), atol=1e-7)
    np.testing.assert_allclose(tan.to_tangent_space(inv[12:13], [[0.3, 0.1, 0.9]]), [[0, 0, 0.9]], atol=1e-7)


def test_shapes_and_values_are_checked(tan):
    with pytest.raises(ValueError, match="tangent must have shape"):
        tan.CornerFrames(np.zeros((2, 3)), np.ones((2, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        tan.CornerFrames(np.full((2, 3, 3), np.nan), np.ones((2, 3)), np.zeros((2, 3, 3)))
