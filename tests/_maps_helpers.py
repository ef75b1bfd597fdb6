"""Shared builders for the wrinkle-map tests (not a test module): meshes with UVs and tangent
frames, and the accuracy measures of issue 20 (height RMS in amplitudes, normal angles)."""

from __future__ import annotations

import numpy as np


def cylinder(nu: int = 24, nv: int = 10, radius: float = 0.5, height: float = 1.6):
    """An open cylinder of quads (triangulated) with a UV seam at theta = 0.

    Returns ``V (nV, 3)``, ``F (nF, 3)`` (outward CCW), per-corner ``uv (nF, 3, 2)`` (u = theta /
    2 pi in 0.05..0.95, v = height, seam corners at u = 0.95 on one side and 0.05 on the other)
    and the analytic MikkTSpace-like frames ``T, sign, N (nF, 3, ...)`` (T along +u, B along +v).
    """
    th = 2 * np.pi * np.arange(nu) / nu
    zz = np.linspace(-height / 2, height / 2, nv)
    V = np.stack([np.tile(radius * np.cos(th), nv), np.tile(radius * np.sin(th), nv), np.repeat(zz, nu)], 1)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv - 1), indexing="xy")
    i, j = i.ravel(), j.ravel()
    a, b = j * nu + i, j * nu + (i + 1) % nu
    c, d = b + nu, a + nu
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    # corner u: the column index (i + 1 wraps to nu at the seam, never to 0)
    ci = np.concatenate([np.stack([i, i + 1, i + 1], 1), np.stack([i, i + 1, i], 1)])
    cj = np.concatenate([np.stack([j, j, j + 1], 1), np.stack([j, j + 1, j + 1], 1)])
    uv = np.stack([0.05 + 0.9 * ci / nu, 0.05 + 0.9 * cj / (nv - 1)], -1)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert (np.einsum("fd,fd->f", n, V[F].mean(1) * [1, 1, 0]) > 0).all()  # outward
    ang = 2 * np.pi * ci / nu
    T = np.stack([-np.sin(ang), np.cos(ang), np.zeros_like(ang)], -1)
    N = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)
    sign = np.ones(F.shape)
    return V, F.astype(np.int64), uv, T, sign, N


def vertex_uvs(fine_uv: np.ndarray, faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-corner fine UVs ``(nF', 3, 2)`` -> ``(corner vertex (nC,), corner uv (nC, 2))``: every
    corner once (a seam vertex appears with each of its UVs)."""
    return faces.ravel(), fine_uv.reshape(-1, 2)


def height_rms_in_amplitudes(sampled: np.ndarray, want: np.ndarray, amplitude: float) -> float:
    return float(np.sqrt(np.mean((sampled - want) ** 2)) / amplitude)


def decode_normals(code: np.ndarray, depth: int, convention: str = "OPENGL") -> np.ndarray:
    t = code.astype(np.float64) / (2**depth - 1) * 2 - 1
    if convention == "DIRECTX":
        t[..., 1] *= -1
    return t


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum("nd,nd->n", a, b), -1, 1)))


def tangent_to_object(ts: np.ndarray, T: np.ndarray, sign: np.ndarray, N: np.ndarray) -> np.ndarray:
    """What the Normal Map node does: ``normalize(x T + y B + z N)``, ``B = sign N x T``."""
    T = T / np.linalg.norm(T, axis=-1, keepdims=True)
    N = N / np.linalg.norm(N, axis=-1, keepdims=True)
    B = np.where(sign < 0, -1.0, 1.0)[..., None] * np.cross(N, T)
    n = ts[..., :1] * T + ts[..., 1:2] * B + ts[..., 2:] * N
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def corner_frames_at_fine_corners(T, sign, N, levels):
    """Base frames interpolated at every fine corner: ``(nC, 3)`` T, ``(nC,)`` sign, ``(nC, 3)`` N."""
    from complex_wrinkle_fields.pipeline.maps.uv import fine_barycentrics

    W = fine_barycentrics(levels)
    t = np.einsum("jck,fkd->fjcd", W, T).reshape(-1, 3)
    n = np.einsum("jck,fkd->fjcd", W, N).reshape(-1, 3)
    s = np.einsum("jck,fk->fjc", W, sign).reshape(-1)
    return t, s, n


def smart_unwrap(bpy, obj) -> None:
    """Smart UV Project on ``obj`` (all faces), as an artist would: seams included."""
    vl = bpy.context.view_layer
    vl.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.uv.smart_project(angle_limit=1.15192, island_margin=0.01)
    bpy.ops.object.mode_set(mode="OBJECT")


def demo_ball(bpy, api, *, last_frame: int = 9, guide_frames: int = 5):
    """The demo's shot (tools/demo.py's scene: a 2,562-vertex icosphere, its camera and lights,
    horizontal wrinkles and a patch turned 90 degrees at ``last_frame``), unwrapped with Smart UV
    Project and solved.  Returns the object."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("cwf_demo", Path(__file__).resolve().parent.parent / "tools" / "demo.py")
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    obj = demo.build_scene(bpy, 5)
    smart_unwrap(bpy, obj)
    bpy.context.view_layer.objects.active = None
    api.generate(obj, axis=(0, 0, 1), wavelength=0.25, amplitude=0.012, frame=1)
    c = np.array([p.center[:] for p in obj.data.polygons])
    facing = np.flatnonzero(np.linalg.norm(c - (0.0, -1.0, 0.2), axis=1) <= 0.65)
    api.add_patch(obj, faces=facing.tolist(), rotate_deg=90)
    api.edit(obj, frame=last_frame)
    api.solve(obj, guide_frames=guide_frames)
    return obj


def quad_sheet(bpy, n: int = 24, name: str = "Sheet"):
    """A bent sheet of n x n quads with hand-made UVs (u = x, v = y, inside 0.05..0.95), smooth
    shaded; returns the object."""
    t = np.linspace(-1.0, 1.0, n + 1)
    X, Y = np.meshgrid(t, t, indexing="xy")
    V = np.stack([X.ravel(), Y.ravel(), 0.25 * np.cos(1.2 * X.ravel()) + 0.1 * Y.ravel() ** 2], 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    a = (j * (n + 1) + i).ravel()
    quads = np.stack([a, a + 1, a + n + 2, a + n + 1], 1)
    me = bpy.data.meshes.new(name)
    me.from_pydata(V.tolist(), [], quads.tolist())
    me.update()
    uv = me.uv_layers.new(name="Hand")
    vert = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", vert)
    uv.data.foreach_set("uv", (0.05 + 0.45 * (V[vert, :2] + 1.0)).ravel())
    me.shade_smooth()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def bending_sheet(bpy, api, n: int = 12):
    """A :func:`quad_sheet` bent by an animated shape key over frames 1..5 (a deforming base),
    with wrinkles generated, edited at frame 5 and solved on it; returns the object."""
    obj = quad_sheet(bpy, n=n)
    obj.shape_key_add(name="Basis")
    kb = obj.shape_key_add(name="Bend")
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    co[:, 2] += 0.3 * co[:, 0] ** 2
    kb.points.foreach_set("co", co.ravel())
    for f, v in ((1, 0.0), (5, 1.0)):
        kb.value = v
        kb.keyframe_insert("value", frame=f)
    obj.cwf.deforming = True
    api.generate(obj, axis=(1, 0.4, 0), wavelength=0.3, amplitude=0.015, frame=1)
    api.edit(obj, frame=5, rotate_deg=60)
    api.solve(obj, guide_frames=5)
    return obj
