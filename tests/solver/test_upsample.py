"""CWF upsampling (solver/upsample.py; supplement §3), on the stencils of solver/loop_stencils.py
(tested in test_loop_stencils.py).

Meshes are built procedurally (``tests/_loop_meshes.py``); the comparisons with the authors' output
use ``shared_dir``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from _loop_meshes import MESHES, grid, icosphere, torus

from solver.loop_stencils import (
    fine_faces,
    loop_S0,
    loop_S1,
    z_samples,
)
from solver.mesh import TriMesh
from solver.upsample import Upsampler, estimate_memory

# --- z upsampling ------------------------------------------------------------------------------


def reference_upsample_z(mesh: TriMesh, omega, z, boundary):
    """A direct, per-sample transcription of supplement §3 (slow path, for checking the fast one)."""
    smp = z_samples(mesh, boundary)
    fs, b, tg, K = smp["face"], smp["bary"], smp["target"], smp["count"]
    u = mesh.corner_vectors(omega)  # (nF, 3, 3), via TriMesh (not the Upsampler's coefficients)
    oij, oik = mesh.corner_edge_omega(omega)
    X = mesh.V
    nNew = mesh.nV + mesh.nE
    Pk = np.einsum("sc,scd->sd", b, X[mesh.F[fs]])
    P = np.zeros((nNew, 3))
    g = np.zeros((nNew, 3))
    np.add.at(P, tg, Pk / K[tg, None])
    np.add.at(g, tg, np.einsum("sc,scd->sd", b, u[fs]) / K[tg, None])
    zf = np.zeros(len(fs), complex)
    for c in range(3):  # z_f(P) = sum_c b_c z_c exp(i (b_{c+1} w(c->c+1) + b_{c+2} w(c->c+2)))
        ph = b[:, (c + 1) % 3] * oij[fs, c] + b[:, (c + 2) % 3] * oik[fs, c]
        zf += b[:, c] * z[mesh.F[fs, c]] * np.exp(1j * ph)
    out = np.zeros(nNew, complex)
    np.add.at(out, tg, zf * np.exp(1j * np.einsum("sd,sd->s", g[tg], P[tg] - Pk)) / K[tg])
    return out, P


def random_field(mesh: TriMesh, seed: int = 0, scale: float = 3.0):
    rng = np.random.default_rng(seed)
    omega = scale * rng.standard_normal(mesh.nE)
    z = rng.uniform(0.2, 1.0, mesh.nV) * np.exp(1j * rng.uniform(-np.pi, np.pi, mesh.nV))
    return omega, z


@pytest.mark.parametrize("boundary", ["free", "fixed"])
@pytest.mark.parametrize("name", ["grid", "icosphere", "boundary_fan1", "boundary_fan2", "interior_fan3"])
def test_fast_z_matches_reference(name: str, boundary: str) -> None:
    V, F = MESHES[name]()
    up = Upsampler(V, F, 2, boundary)
    omega, z = random_field(up.base)
    got = up.frame(omega, z)
    mesh, om, zz = up.base, omega, z
    for lv in range(2):
        zz, P = reference_upsample_z(mesh, om, zz, boundary)
        np.testing.assert_allclose(P, loop_S0(mesh, boundary) @ mesh.V, atol=1e-14)
        if lv == 0:
            om = loop_S1(mesh, boundary) @ om
            mesh = TriMesh(P, fine_faces(mesh))
    np.testing.assert_allclose(got.z, zz, atol=1e-13)
    np.testing.assert_allclose(got.positions, P, atol=1e-14)
    if boundary == "fixed":  # boundary vertices keep position and z
        bv = np.flatnonzero(up.base.boundary_vertices)
        np.testing.assert_allclose(got.z[bv], z[bv], atol=1e-15)
        np.testing.assert_allclose(got.positions[bv], V[bv], atol=1e-15)


def test_plane_wave_flat_grid() -> None:
    """e^{i k.x} on a flat grid: vertex values are reproduced exactly at every level (the corner
    vectors of an exact 1-form on a plane are k, and S0/S1 preserve it); the wave between the
    vertices (piecewise-linear, as rendered) converges to the analytic one as levels rise."""
    V, F = grid(9, 9, jitter=0.25, seed=3)
    kvec = np.array([9.0, -5.0, 0.0])  # about 1.6 rad per coarse edge
    a = 0.7
    base = TriMesh(V, F)
    omega = base.d0 @ (V @ kvec)
    z = a * np.exp(1j * (V @ kvec))
    vert_err, pl_err = [], []
    for L in range(1, 5):
        up = Upsampler(V, F, L, "free")
        fr = up.frame(omega, z)
        X = fr.positions
        vert_err.append(np.abs(fr.z - a * np.exp(1j * (X @ kvec))).max())
        cent = X[up.faces].mean(axis=1)
        pl_err.append(np.abs(fr.z[up.faces].mean(axis=1) - a * np.exp(1j * (cent @ kvec))).max())
        assert np.abs(fr.z).max() <= a * (1 + 1e-12)
        assert np.isfinite(fr.z).all()
    print("plane wave, levels 1-4: vertex errors", [f"{e:.2e}" for e in vert_err])
    print("plane wave, levels 1-4: piecewise-linear (centroid) errors", [f"{e:.2e}" for e in pl_err])
    assert max(vert_err) < 1e-12
    assert all(e1 < 0.5 * e0 for e0, e1 in zip(pl_err, pl_err[1:], strict=False))
    assert pl_err[-1] < 2e-3 * a


def test_plane_wave_curved_surface_converges() -> None:
    """On a curved (bumpy) grid the transport with the averaged in-plane vector is approximate:
    the vertex error is nonzero, falls as levels rise (by less each level) and stays small."""
    V, F = grid(9, 9)
    V[:, 2] = 0.08 * np.sin(2 * np.pi * V[:, 0]) * np.cos(2 * np.pi * V[:, 1])
    kvec = np.array([8.0, 4.0, 0.0])
    base = TriMesh(V, F)
    omega = base.d0 @ (V @ kvec)
    z = np.exp(1j * (V @ kvec))
    errs = []
    for L in range(1, 5):
        fr = Upsampler(V, F, L).frame(omega, z)
        errs.append(np.abs(fr.z - np.exp(1j * (fr.positions @ kvec))).max())
        assert np.abs(fr.z).max() <= 1 + 1e-12
    steps = np.diff([0.0] + errs)
    print("bumpy plane wave, levels 1-4: vertex errors", [f"{e:.2e}" for e in errs])
    assert errs[0] < 1e-3
    assert all(e1 < e0 for e0, e1 in zip(errs, errs[1:], strict=False))
    assert all(abs(s1) < abs(s0) for s0, s1 in zip(steps, steps[1:], strict=False))


def test_deforming_base_mesh_matches_fresh_precomputation() -> None:
    V, F = grid(6, 6, jitter=0.2)
    up = Upsampler(V, F, 2)
    omega, z = random_field(up.base, seed=4)
    V2 = V.copy()
    V2[:, 2] = 0.2 * np.sin(3 * V[:, 0]) + 0.1 * V[:, 1] ** 2
    a = up.frame(omega, z, V=V2)
    b = Upsampler(V2, F, 2).frame(omega, z)
    np.testing.assert_allclose(a.z, b.z, atol=1e-13)
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-14)
    np.testing.assert_allclose(a.normals, b.normals, atol=1e-13)
    c = up.frame(omega, z)  # static path afterwards is unaffected
    np.testing.assert_allclose(c.positions, up.positions)


def test_iter_frames_sequential_and_processes() -> None:
    V, F = torus(10, 6)
    up = Upsampler(V, F, 2)
    rng = np.random.default_rng(5)
    oms = rng.standard_normal((3, up.base.nE))
    zs = np.exp(1j * rng.uniform(-3, 3, (3, up.base.nV)))
    direct = [up.frame(o, z).z for o, z in zip(oms, zs, strict=True)]
    seq = [f.z for f in up.iter_frames(oms, zs)]
    par = [f.z for f in up.iter_frames(oms, zs, processes=2)]
    for d, s, p in zip(direct, seq, par, strict=True):
        np.testing.assert_array_equal(d, s)
        np.testing.assert_array_equal(d, p)
    Vs = [V * (1 + 0.1 * i) for i in range(3)]
    frames = list(up.iter_frames(oms, zs, Vs, processes=2))
    fresh = Upsampler(Vs[2], F, 2)
    np.testing.assert_allclose(frames[2].positions, fresh.positions, atol=1e-14)
    np.testing.assert_allclose(frames[2].normals, fresh.normals, atol=1e-13)
    np.testing.assert_allclose(frames[2].z, fresh.frame(oms[2], zs[2]).z, atol=1e-13)


def test_displaced_and_outputs() -> None:
    V, F = icosphere(1)
    up = Upsampler(V, F, 1)
    omega, z = random_field(up.base, seed=6)
    fr = up.frame(omega, z)
    np.testing.assert_allclose(np.linalg.norm(fr.normals, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(fr.displaced(0.5), fr.positions + 0.5 * fr.z.real[:, None] * fr.normals)
    np.testing.assert_allclose(fr.amplitude * np.exp(1j * fr.phase), fr.z, atol=1e-15)
    assert up.faces.shape == (4 * F.shape[0], 3) and up.n_vertices == fr.z.size


def test_bad_input() -> None:
    V, F = grid(4, 4)
    for bad in (-1, 7, 2.5, True, "2"):
        with pytest.raises(ValueError, match="levels"):
            Upsampler(V, F, bad)
    with pytest.raises(ValueError, match="boundary mode"):
        Upsampler(V, F, 1, "clamped")
    with pytest.raises(ValueError, match=r"needs about .* GB .* memory budget of"):
        Upsampler(V, F, 6, memory_budget=estimate_memory(V.shape[0], 6) - 1)
    up = Upsampler(V, F, 1)
    om, z = random_field(up.base)
    with pytest.raises(ValueError, match="omega must have shape"):
        up.frame(om[:-1], z)
    with pytest.raises(ValueError, match="z must have shape"):
        up.frame(om, z[:, None])
    with pytest.raises(ValueError, match="V must have shape"):
        up.frame(om, z, V=V[:-1])
    Vbad = V.copy()
    Vbad[5] = Vbad[6]  # collapses the faces between vertices 5 and 6
    with pytest.raises(ValueError, match="degenerate"):
        up.frame(om, z, V=Vbad)
    with pytest.raises(ValueError, match="NaN"):
        up.frame(np.where(np.arange(om.size) == 3, np.nan, om), z)


def test_levels_zero_is_identity() -> None:
    V, F = torus(8, 5)
    up = Upsampler(V, F, 0)
    om, z = random_field(up.base)
    fr = up.frame(om, z)
    np.testing.assert_array_equal(fr.z, z)
    np.testing.assert_array_equal(fr.positions, V)
    np.testing.assert_array_equal(up.faces, F)


# --- reference data ------------------------------------------------------------------------------


@pytest.mark.shared
@pytest.mark.parametrize("L", [2, 3])
def test_authors_oracle(shared_dir, L: int) -> None:
    """The authors' upsampling of one solved bunny frame (free boundary, scale 1)."""
    from scipy.spatial import cKDTree

    from solver.io import read_obj, read_omega, read_zvals

    d = shared_dir / "data" / "bunny_localRotation_frame25"
    V, F = read_obj(d / "mesh.obj")
    omega = read_omega(d / "omega.txt", TriMesh(V, F).nE)
    z = read_zvals(d / "zvals.txt", V.shape[0])
    Va, Fa = read_obj(d / f"authors_wrinkled_L{L}.obj")
    za = np.loadtxt(d / f"authors_z_L{L}.txt")
    za = za[:, 0] + 1j * za[:, 1]
    up = Upsampler(V, F, L, "free")
    fr = up.frame(omega, z)
    disp = fr.displaced(1.0)
    assert disp.shape == Va.shape
    dist, idx = cKDTree(disp).query(Va)  # their vertex order differs (edge order)
    assert np.unique(idx).size == idx.size
    zerr = np.abs(fr.z[idx] - za).max()
    print(f"L{L}: max position error {dist.max():.2e}, max z error {zerr:.2e}")
    assert dist.max() < 1e-10
    assert zerr < 1e-10
    assert {tuple(sorted(f)) for f in idx[Fa].tolist()} == {tuple(sorted(f)) for f in up.faces.tolist()}


@pytest.mark.shared
@pytest.mark.parametrize("L", [2, 4])
def test_bunny_first_keyframe(shared_dir, L: int) -> None:
    from solver.io import read_obj, read_omega, read_zvals

    d = shared_dir / "data" / "bunny_localRotation"
    V, F = read_obj(d / "mesh.obj")
    base = TriMesh(V, F)
    omega = read_omega(d / "omega.txt", base.nE)
    z = read_zvals(d / "zvals.txt", base.nV)
    up = Upsampler(V, F, L)
    fr = up.frame(omega, z)
    nV, nE, nF = base.nV, base.nE, base.nF
    for _ in range(L):  # closed mesh: V' = V + E, F' = 4F, E' = 2E + 3F
        nV, nE, nF = nV + nE, 2 * nE + 3 * nF, 4 * nF
    assert up.n_vertices == nV and fr.z.shape == (nV,) and up.faces.shape == (nF, 3)
    assert np.isfinite(fr.z).all() and np.isfinite(fr.displaced(1.0)).all()
    assert np.abs(fr.z).max() <= np.abs(z).max() * (1 + 1e-12)
    assert sp.issparse(up._levels[0].S0)


def test_pickle_roundtrip_for_spawned_workers() -> None:
    import pickle

    V, F = grid(5, 5)
    up = Upsampler(V, F, 2, "fixed")
    om, z = random_field(up.base, seed=8)
    ref = up.frame(om, z).z
    up2 = pickle.loads(pickle.dumps(up))
    np.testing.assert_array_equal(up2.frame(om, z).z, ref)


# --- the per-frame kernel: composed transport, float32 heights, the float64 sine table -----------


def test_cos_sin64_table_matches_libm() -> None:
    """solver.upsample's float64 cos/sin (table + short series, used because numpy's float64
    sin/cos are scalar libm calls): within 7e-16 of numpy's up to |theta| = 1000 (measured
    6.7e-16), the cos-only call gives the same bits, the input is left alone."""
    from solver.upsample import _cos_sin64

    rng = np.random.default_rng(3)
    theta = np.concatenate([rng.uniform(-r, r, 20_000) for r in (0.01, 1, 10, 100, 1000)])
    theta = np.concatenate([theta, np.arange(-8, 9) * np.pi / 512, [0.0, np.pi, -np.pi, 2 * np.pi]])
    keep = theta.copy()
    work = [np.empty_like(theta) for _ in range(4)] + [np.empty(theta.shape, np.int64)]
    c, s, c2 = np.empty_like(theta), np.empty_like(theta), np.empty_like(theta)
    _cos_sin64(theta, c, s, work)
    _cos_sin64(theta, c2, None, work)
    np.testing.assert_array_equal(theta, keep)
    np.testing.assert_array_equal(c2, c)
    assert np.abs(c - np.cos(theta)).max() < 7e-16
    assert np.abs(s - np.sin(theta)).max() < 7e-16


@pytest.mark.parametrize("boundary", ["free", "fixed"])
@pytest.mark.parametrize("name", ["grid", "icosphere", "boundary_fan2", "interior_fan3"])
def test_composed_transport_equals_step_by_step(name: str, boundary: str) -> None:
    """The static path's precomputed ``T`` (corner vectors, sample average and dot product
    composed into one sparse operator of omega) gives the transport phases of applying the three
    steps one after the other (the deforming path's ``chain_transport``), on every level."""
    V, F = MESHES[name]()
    up = Upsampler(V, F, 3, boundary)
    rng = np.random.default_rng(7)
    om = rng.standard_normal(up.base.nE)
    for L in up._levels:
        geo = L.geometry(L.mesh.V)
        T, T_irr = L.transport_matrices(geo, np.float64)
        t, t_irr = L.chain_transport(geo, om)
        scale = max(1.0, np.abs(t).max())
        np.testing.assert_allclose((T @ om).reshape(6, -1), t, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(T_irr @ om, t_irr, rtol=0, atol=1e-13 * scale)
        assert T.shape == (6 * L.mesh.nF, L.mesh.nE)
        if L.S1 is not None:
            om = L.S1 @ om


# Measured float32 error of Upsampler.heights relative to max |z'| (float64 frame()): at most
# 4.0e-7 on the procedural meshes below (levels 1-3, omega scales 1-10), 3.1e-7 on the bunny
# oracle frame (levels 2-3) and 4.6e-7 on the bunny keyframe at level 4.
F32_REL_BOUND = 2e-6


@pytest.mark.parametrize("boundary", ["free", "fixed"])
@pytest.mark.parametrize("name", ["grid", "torus", "icosphere", "boundary_fan2", "interior_fan3"])
def test_heights_float32_within_bound_of_float64(name: str, boundary: str) -> None:
    V, F = MESHES[name]()
    for L in (1, 3):
        up = Upsampler(V, F, L, boundary)
        for field_scale in (1.0, 10.0):
            om, z = random_field(up.base, seed=L, scale=field_scale)
            ref = up.frame(om, z).z
            h = up.heights(om, z, scale=2.5)
            assert h.dtype == np.float32 and h.shape == (up.n_vertices,)
            assert np.abs(h - 2.5 * ref.real).max() <= F32_REL_BOUND * 2.5 * np.abs(ref).max()
            # float64 heights are frame()'s real part (the same arithmetic; the scale applied inside)
            np.testing.assert_array_equal(up.heights(om, z, dtype=np.float64), ref.real)
            h64 = up.heights(om, z, scale=2.5, dtype=np.float64)
            np.testing.assert_allclose(h64, 2.5 * ref.real, rtol=0, atol=1e-15 * np.abs(ref).max())


@pytest.mark.shared
def test_heights_float32_on_the_authors_oracle(shared_dir) -> None:
    """float32 heights against the authors' upsampled bunny frame (level 3): within the float32
    bound of max |z| (the float64 path matches to 1e-10, test_authors_oracle)."""
    from scipy.spatial import cKDTree

    from solver.io import read_obj, read_omega, read_zvals

    d = shared_dir / "data" / "bunny_localRotation_frame25"
    V, F = read_obj(d / "mesh.obj")
    omega = read_omega(d / "omega.txt", TriMesh(V, F).nE)
    z = read_zvals(d / "zvals.txt", V.shape[0])
    Va, _ = read_obj(d / "authors_wrinkled_L3.obj")
    za = np.loadtxt(d / "authors_z_L3.txt")
    up = Upsampler(V, F, 3, "free")
    _, idx = cKDTree(up.frame(omega, z).displaced(1.0)).query(Va)
    h = up.heights(omega, z)
    err = np.abs(h[idx] - za[:, 0]).max()
    print(f"float32 heights vs the authors' Re z (L3): {err:.2e} (max |z| {np.abs(za[:, 0] + 1j * za[:, 1]).max():.3g})")
    assert err <= F32_REL_BOUND * np.abs(za[:, 0] + 1j * za[:, 1]).max()


def test_heights_input_checks_and_level_zero() -> None:
    V, F = grid(4, 4)
    up0 = Upsampler(V, F, 0)
    om, z = random_field(up0.base)
    np.testing.assert_array_equal(up0.heights(om, z, scale=2.0), (2.0 * z.real).astype(np.float32))
    up = Upsampler(V, F, 1)
    with pytest.raises(ValueError, match="dtype must be float32 or float64"):
        up.heights(om, z, dtype=np.float16)
    with pytest.raises(ValueError, match="scale must be finite"):
        up.heights(om, z, scale=np.inf)
    with pytest.raises(ValueError, match="omega must have shape"):
        up.heights(om[:-1], z)
    with pytest.raises(ValueError, match="dtype must be float32 or float64"):
        up.prepare(np.int32)


def test_prepare_and_pickle_keep_results() -> None:
    """prepare() only moves work earlier; a pickled upsampler (spawned workers) gives the same
    bits in both precisions."""
    import pickle

    V, F = torus(10, 6)
    om, z = random_field(Upsampler(V, F, 0).base, seed=9)
    lazy = Upsampler(V, F, 2)
    ref, ref32 = lazy.frame(om, z).z, lazy.heights(om, z)
    eager = Upsampler(V, F, 2).prepare(np.float64).prepare(np.float32)
    np.testing.assert_array_equal(eager.frame(om, z).z, ref)
    np.testing.assert_array_equal(eager.heights(om, z), ref32)
    again = pickle.loads(pickle.dumps(eager))
    np.testing.assert_array_equal(again.frame(om, z).z, ref)
    np.testing.assert_array_equal(again.heights(om, z), ref32)


def test_threads_give_the_same_bits() -> None:
    """Threads split the face blocks and the sparse products' rows: the same arithmetic on each
    value, so frame() and heights() do not depend on the thread count (and a bad count is refused)."""
    V, F = grid(40, 40, jitter=0.2)  # 3042 faces: several blocks and row parts from level 1 on
    om, z = random_field(Upsampler(V, F, 0).base, seed=11)
    one = Upsampler(V, F, 2)
    ref, ref32 = one.frame(om, z).z, one.heights(om, z, scale=1.5)
    for n in (2, 3):
        up = Upsampler(V, F, 2, threads=n)
        np.testing.assert_array_equal(up.frame(om, z).z, ref)
        np.testing.assert_array_equal(up.heights(om, z, scale=1.5), ref32)
        Vd = V + np.c_[np.zeros((V.shape[0], 2)), 0.1 * np.sin(3 * V[:, 0])]
        np.testing.assert_array_equal(up.frame(om, z, Vd).z, one.frame(om, z, Vd).z)
    one.threads = 2  # may change between frames
    np.testing.assert_array_equal(one.frame(om, z).z, ref)
    for bad in (0, 65, 1.5, True):
        with pytest.raises(ValueError, match="threads must be an integer"):
            Upsampler(V, F, 1, threads=bad)
