"""Keyframes from the compression of a deformation (``solver.compression``) on analytic cases.

Each case deforms a mesh by a map whose principal stretches are known in closed form, and checks
the generated keyframe's wave vectors (per face, from its 1-form on the deformed surface) against
the analytic direction of most compression: median angle <= 5 degrees on the compressed faces,
amplitude exactly zero where the surface is stretched.
"""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import cylinder, grid

from solver.compression import (
    DegenerateFaceError,
    NotCompressedError,
    compression_field,
    compression_keyframe,
    compression_response,
    face_wave_vectors,
)
from solver.mesh import TriMesh

SETTINGS = dict(threshold=0.02, gain=10.0, smoothing=0.05)


def _angles_deg(k: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Angle between lines (no sign) of ``k`` and ``d`` (both ``(n, 3)``), degrees."""
    kn = k / np.linalg.norm(k, axis=1, keepdims=True)
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.abs(np.sum(kn * dn, axis=1)), 0.0, 1.0)))


def _generated(rest: TriMesh, V: np.ndarray, wavelength: float = 0.3):
    res = compression_keyframe(rest.V, V, rest.F, wavelength, 0.02, **SETTINGS)
    k = face_wave_vectors(TriMesh(V, rest.F), res.key.omega)
    return res, k


def test_tube_shortened_along_its_axis_has_its_wave_vector_along_the_axis():
    tube = cylinder(nu=32, nv=16, radius=0.5, height=2.0)
    V = tube.V * [1.0, 1.0, 0.8]  # 20% shorter, the circumference unchanged
    res, k = _generated(tube, V)
    comp = res.compression
    assert np.allclose(comp.stretch[:, 0], 1.0, atol=1e-9) and np.allclose(comp.stretch[:, 1], 0.8, atol=1e-9)
    assert np.median(_angles_deg(comp.direction, np.tile([0, 0, 1.0], (tube.nF, 1)))) < 1e-6
    ang = _angles_deg(k, np.tile([0.0, 0.0, 1.0], (tube.nF, 1)))
    print(f"tube: median {np.median(ang):.3f} deg, max {ang.max():.3f} deg")
    assert np.median(ang) <= 5.0
    assert ang.max() < 1.0  # oriented consistently: no face whose three vertices disagree in sign
    assert (res.response == 1.0).all()  # 20% > threshold + 1/gain: the full amplitude everywhere
    assert np.allclose(res.key.amp, 0.02)
    # the wavelength is the one asked for (on the deformed tube)
    assert np.median(np.linalg.norm(k, axis=1)) == pytest.approx(2 * np.pi / 0.3, rel=0.02)


def test_sheet_sheared_30_degrees_is_compressed_at_the_analytic_angle():
    sheet = grid(n=24, size=2.0)
    g = np.tan(np.radians(30.0))
    V = sheet.V.copy()
    V[:, 0] += g * sheet.V[:, 1]  # simple shear x' = x + tan(30 deg) y
    # F F^T = [[1 + g^2, g], [g, 1]]: its smallest eigenvector is at phi_max + 90 degrees with
    # tan(2 phi_max) = 2 g / g^2 = 2 / g; the smallest stretch is sqrt of its eigenvalue
    phi = 0.5 * np.arctan2(2.0 * g, g * g) + np.pi / 2
    d = np.tile([np.cos(phi), np.sin(phi), 0.0], (sheet.nF, 1))
    s2 = np.sqrt(((2 + g * g) - g * np.sqrt(g * g + 4)) / 2)
    res, k = _generated(sheet, V)
    assert np.allclose(res.compression.stretch[:, 1], s2, atol=1e-9)
    assert np.abs(_angles_deg(res.compression.direction, d)).max() < 1e-6
    ang = _angles_deg(k, d)
    print(f"shear: compression at {np.degrees(phi):.2f} deg, {100 * (1 - s2):.1f}%; wave vectors median "
          f"{np.median(ang):.3f} deg off, 95th pct {np.percentile(ang, 95):.3f}")
    assert np.median(ang) <= 5.0


def test_sheet_stretched_uniformly_gives_no_wrinkles():
    sheet = grid(n=12)
    with pytest.raises(NotCompressedError, match="every face is stretched") as exc:
        compression_keyframe(sheet.V, sheet.V * 1.2, sheet.F, 0.3, 0.02, **SETTINGS)
    assert exc.value.largest == pytest.approx(-0.2)
    with pytest.raises(NotCompressedError, match=r"most compressed face: 0.0%"):  # no deformation at all
        compression_keyframe(sheet.V, sheet.V.copy(), sheet.F, 0.3, 0.02, **SETTINGS)


def test_sheet_compressed_on_one_half_has_wrinkles_on_that_half_only():
    sheet = grid(n=25, size=2.0)  # a vertex column at x = 1
    x = sheet.V[:, 0] - 1.0
    V = sheet.V.copy()
    V[:, 0] = 1.0 + np.where(x < 0, 0.8 * x, 1.1 * x)  # x < 1: 20% shorter; x > 1: 10% longer
    res, k = _generated(sheet, V)
    cx = sheet.V[sheet.F].mean(axis=1)[:, 0] - 1.0
    left, right = cx < 0, cx > 0
    # the right half is stretched along x and unchanged along y: no compression (1 - s2 = 0)
    assert np.allclose(res.compression.compression[left], 0.2) and (res.compression.compression[right] < 1e-12).all()
    ang = _angles_deg(k[left], np.tile([1.0, 0.0, 0.0], (left.sum(), 1)))
    print(f"half: median {np.median(ang):.3f} deg on the compressed half")
    assert np.median(ang) <= 5.0
    assert (res.response[right] == 0).all() and (res.response[left] == 1).all()
    # vertex amplitudes: zero on every stretched face away from the seam (its vertices touch no
    # compressed face), the full amplitude on the compressed half away from it
    amp_f = res.key.amp[sheet.F]
    h = 2.0 / 24
    assert (amp_f[cx > h] == 0).all()
    assert np.allclose(amp_f[cx < -h], 0.02)
    assert (res.key.z[res.key.amp == 0] == 0).all()  # the phase there is not even defined


def test_gathered_sheet_wave_vector_turns_with_the_compression():
    """A radial map whose hoops are compressed more than its radii: the most compressed direction
    turns a full circle around the centre (a gathered skirt); the wave field follows it."""
    sheet = grid(n=41, size=2.0)
    p = sheet.V[:, :2] - 1.0
    r = np.linalg.norm(p, axis=1)
    a, b = 0.3, 0.5
    V = sheet.V.copy()
    V[:, :2] = 1.0 + p * (1.0 - a / np.sqrt(r * r + b * b))[:, None]  # f(r)/r < f'(r): hoops shrink most
    res, k = _generated(sheet, V, wavelength=0.2)
    c = V[sheet.F].mean(axis=1)[:, :2] - 1.0
    hoop = np.c_[-c[:, 1], c[:, 0], np.zeros(sheet.nF)]
    away = np.linalg.norm(c, axis=1) > 0.3  # the direction is undefined at the centre (isotropic)
    assert np.median(_angles_deg(res.compression.direction[away], hoop[away])) < 1.0
    ang = _angles_deg(k[away], hoop[away])
    print(f"gathered: median {np.median(ang):.3f} deg, 90th pct {np.percentile(ang, 90):.3f}")
    assert np.median(ang) <= 5.0


def test_smoothing_removes_face_noise_from_the_direction():
    """Jittered deformed positions make the per-face directions noisy; the line-field smoothing
    gives wave vectors closer to the underlying compression than the raw face directions."""
    sheet = grid(n=30, size=2.0)
    V = sheet.V * [0.8, 1.0, 1.0]
    rng = np.random.default_rng(3)
    V = V + rng.normal(scale=0.006, size=V.shape) * [1, 1, 0]
    ex = np.tile([1.0, 0, 0], (sheet.nF, 1))
    res, k = _generated(sheet, V)  # the default smoothing (0.05 wavelengths)
    raw = np.median(_angles_deg(res.compression.direction, ex))
    smooth = np.median(_angles_deg(k, ex))
    res, k = compression_keyframe(sheet.V, V, sheet.F, 0.3, 0.02, **{**SETTINGS, "smoothing": 0.5}), None
    longer = np.median(_angles_deg(face_wave_vectors(TriMesh(V, sheet.F), res.key.omega), ex))
    print(f"noisy: raw face directions {raw:.2f} deg, smoothed wave vectors {smooth:.2f} deg (0.05 wavelengths), "
          f"{longer:.2f} deg (0.5)")
    assert smooth < 0.5 * raw and longer < 0.1 * raw


def test_amplitude_response_threshold_and_gain():
    c = np.array([-0.1, 0.0, 0.02, 0.05, 0.12, 0.5])
    assert np.allclose(compression_response(c, 0.02, 10.0), [0, 0, 0, 0.3, 1.0, 1.0])
    for bad in (dict(threshold=1.0, gain=1.0), dict(threshold=-0.1, gain=1.0), dict(threshold=0.0, gain=0.0)):
        with pytest.raises(ValueError, match="compression"):
            compression_response(c, **bad)


def test_degenerate_faces_are_named():
    sheet = grid(n=6)
    rest = sheet.V.copy()
    f = 7
    rest[sheet.F[f, 2]] = 0.5 * (rest[sheet.F[f, 0]] + rest[sheet.F[f, 1]])  # collapse face 7 onto an edge
    with pytest.raises(DegenerateFaceError, match=r"rest faces are degenerate .*face 7") as exc:
        compression_field(rest, sheet.V * 0.9, sheet.F)
    assert exc.value.face == f and exc.value.which == "rest"
    with pytest.raises(ValueError, match="same vertices"):
        compression_field(sheet.V[:-1], sheet.V, sheet.F)


def test_quads_are_measured_as_one_face():
    """A tube bent into an arc (the inside shortened along the axis): per triangle, the strain of
    a quad that is not deformed affinely is biased; the quad's averaged tensor is not."""
    t = cylinder(nu=24, nv=10, radius=0.5)
    quad = np.r_[np.arange(t.nF // 2), np.arange(t.nF // 2)]  # _procedural splits quad i into i and i + nF/2
    R = 2.0
    th, r = t.V[:, 2] / R, R - t.V[:, 0]
    V = np.c_[R - r * np.cos(th), t.V[:, 1], r * np.sin(th)]
    c = t.V[t.F].mean(axis=1)[:, 2] / R
    axial = np.c_[np.sin(c), np.zeros(t.nF), np.cos(c)]  # the bent axis' tangent at the face
    per_tri = compression_field(t.V, V, t.F)
    per_quad = compression_field(t.V, V, t.F, groups=quad)
    sel = per_quad.compression > 0.05
    a_tri = _angles_deg(per_tri.direction[sel], axial[sel])
    a_quad = _angles_deg(per_quad.direction[sel], axial[sel])
    print(f"bent tube: per triangle median {np.median(a_tri):.2f} max {a_tri.max():.2f} deg, per quad median "
          f"{np.median(a_quad):.2f} max {a_quad.max():.2f} deg")
    assert np.median(a_quad) < 2.0 and a_quad.max() < 5.0 and np.median(a_tri) > 3.0
    assert np.allclose(per_quad.stretch[: t.nF // 2], per_quad.stretch[t.nF // 2:])  # one compression per quad
    # an affine map: the grouping changes nothing
    W = t.V * [1.0, 1.0, 0.8]
    a, b = compression_field(t.V, W, t.F), compression_field(t.V, W, t.F, groups=quad)
    assert np.allclose(a.stretch, b.stretch) and np.allclose(np.abs(np.sum(a.direction * b.direction, axis=1)), 1.0)


def test_wave_vectors_agree_in_sign_with_the_keyframe_before():
    """The orientation of a line field is arbitrary; a keyframe's is synchronised with its
    reference, so consecutive keyframes are not interpolated through a half turn."""
    sheet = grid(n=20, size=2.0)
    first = compression_keyframe(sheet.V, sheet.V * [0.8, 1.0, 1.0], sheet.F, 0.3, 0.02, **SETTINGS).key
    a = np.radians(30.0)
    Rm = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    V = sheet.V @ Rm.T @ np.diag([0.8, 1.0, 1.0]) @ Rm  # compressed 30 degrees further round
    mesh = TriMesh(V, sheet.F)
    k_ref = face_wave_vectors(mesh, first.omega)
    for sign in (1.0, -1.0):
        nxt = compression_keyframe(sheet.V, V, sheet.F, 0.3, 0.02, **SETTINGS, reference=sign * first.omega).key
        agree = np.sum(face_wave_vectors(mesh, nxt.omega) * sign * k_ref, axis=1)
        assert (agree > 0).all(), sign
