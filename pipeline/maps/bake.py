"""One object's wrinkle-map bake: the per-frame hook that turns an upsampled frame into its maps.

:class:`MapBaker` does all per-layout work once (fine-corner UVs, the UV-space rasterisation of
the fine triangles, the margin, the static tangent frames) and then
:meth:`MapBaker.write_frame` takes one frame's upsampled result (``solver.upsample``'s
``UpsampledFrame``: fine ``positions``, ``normals``, ``z``) and stages that frame's files.  The
single-process bake loop, a farm chunk and a Dask task all call the same hook on the frames they
own (each with its own baker built from the same :class:`MapInputs`, which pickle and save to
``.npz``), so every process writes the same bytes for a frame; :meth:`MapBaker.commit` (once, at
the end) swaps the whole sequence in.

Per frame, on the fine mesh of the PC2 bake (same levels, same scale):

- **height** = ``scale * Re(z)`` per fine vertex, the signed displacement the PC2 bake adds along
  the normal of the un-wrinkled Loop surface (supplement §1.3, ``UpsampledFrame.displaced``), in
  scene units (times ``unit_scale``, the object's scale), interpolated linearly over each fine
  triangle to the texel centres it covers;
- **normal** = the unit normal of the wrinkled fine surface (area-weighted vertex normals of the
  displaced positions, as ``solver.upsample.vertex_normals``) in the base mesh's tangent frame at
  each fine corner (``tangent``), interpolated over the fine triangle and renormalised; OpenGL
  (green = +bitangent) or DirectX (green flipped); RGB = ``(n + 1) / 2``.

Why rasterise the fine triangles rather than evaluate the wrinkle field at texel centres: the
maps must reproduce the PC2 bake, which *is* the fine mesh (linear over its triangles in the
renderer), and the per-layout work then leaves a fixed sparse product per map and frame.
Measured at 2048 x 2048 on the 2,562-vertex icosphere at 3 levels (2.6M covered texels, one run,
load 6, Y 2.49 s): only the ``cos``/``sin`` and corner sum of the field's extension at the texel
centres (3 corners each, height only, without the phases, positions or the normal's gradient)
took 1.50 s, the whole rasterised height and normal images 1.32 s (``docs/performance.md``, Wrinkle maps).
No bpy.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ...solver.upsample import vertex_normals
from ..errors import BakeError, MeshError
from .margin import margin_index
from .raster import rasterise
from .spec import MapSpec
from .tangent import CornerFrames, fine_inverse_frames, to_tangent_space
from .uv import check_uv_range, fine_corner_uvs
from .writers import MapSequence, map_file_name, write_exr, write_png

__all__ = ["MapInputs", "MapBaker", "write_frames", "finish", "unfinish", "frame_files"]

log = logging.getLogger(__name__)

#: margin texels this close to their island (pixels) continue the island's triangle linearly
EXTRAPOLATE = 2.0


def _barycentric(tri_uv: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``(n, 3)`` barycentric coordinates (any sign) of points ``p (n, 2)`` in ``tri_uv (n, 3, 2)``."""
    a = tri_uv[:, 0]
    v0, v1, v2 = tri_uv[:, 1] - a, tri_uv[:, 2] - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - b1 - b2, b1, b2], axis=1)



@dataclass
class MapInputs:
    """Everything a map bake needs besides the frames; plain arrays and values (picklable).

    Attributes:
        object_name: the source object's name (file names, sidecar).
        spec: the checked request (:class:`MapSpec`).
        uv_name: the UV map's name (the resolved one, never None).
        base_corner_uv: ``(nF, 3, 2) float64`` UVs of the base triangles' corners, solver order.
        levels: upsampling levels of the fine mesh.
        scale: the bake's wrinkle scale (as the PC2 bake's ``scale``).
        unit_scale: object-space length -> scene units (the object's mean scale).
        frames: the base mesh's corner tangent frames (static base), or None when every frame
            brings its own (a deforming base) or no normal map is baked.
        meta: more sidecar fields (``source``, ``solve_id``, ...), JSON-ready.
    """

    object_name: str
    spec: MapSpec
    uv_name: str
    base_corner_uv: np.ndarray
    levels: int
    scale: float = 1.0
    unit_scale: float = 1.0
    frames: CornerFrames | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def save(self, path: str | os.PathLike[str], frames: Sequence[CornerFrames] | None = None) -> None:
        """Write to an ``.npz`` (farm job folders, the UI's bake process); :meth:`load` reads it back.

        ``frames``: a deforming base's tangent frames per baked frame, kept beside (:meth:`load_frames`).
        """
        import json

        arrays = {"base_corner_uv": np.asarray(self.base_corner_uv, dtype=np.float64)}
        if self.frames is not None:
            arrays.update(tangent=self.frames.tangent, sign=self.frames.sign, normal=self.frames.normal)
        if frames is not None:
            arrays.update(mf_tangent=np.stack([f.tangent for f in frames]), mf_sign=np.stack([f.sign for f in frames]),
                          mf_normal=np.stack([f.normal for f in frames]))
        head = {"object_name": self.object_name, "spec": self.spec.as_dict(), "uv_name": self.uv_name,
                "levels": int(self.levels), "scale": float(self.scale), "unit_scale": float(self.unit_scale),
                "meta": self.meta}
        np.savez(path, head=np.array(json.dumps(head)), **arrays)

    @classmethod
    def load(cls, path: Any) -> MapInputs:
        """The inputs :meth:`save` wrote to ``path`` (a path or a binary file)."""
        with np.load(path, allow_pickle=False) as z:
            return cls.from_npz(z)

    @classmethod
    def from_npz(cls, z: Any) -> MapInputs:
        """The inputs in an open ``.npz`` that :meth:`save` wrote (``KeyError`` for a missing array)."""
        import json

        head = json.loads(str(z["head"]))
        frames = CornerFrames(z["tangent"], z["sign"], z["normal"]) if "tangent" in z else None
        spec = head.pop("spec")
        spec["maps"] = tuple(spec["maps"])
        return cls(spec=MapSpec(**spec), base_corner_uv=z["base_corner_uv"], frames=frames, **head)

    @staticmethod
    def load_frames(path: Any) -> list[CornerFrames] | None:
        """The per-frame tangent frames :meth:`save` kept in ``path``, or None."""
        with np.load(path, allow_pickle=False) as z:
            return MapInputs.frames_from_npz(z)

    @staticmethod
    def frames_from_npz(z: Any) -> list[CornerFrames] | None:
        if "mf_tangent" not in z:
            return None
        return [CornerFrames(t, s, n) for t, s, n in zip(z["mf_tangent"], z["mf_sign"], z["mf_normal"], strict=True)]


class MapBaker:
    """The maps of one object, frame by frame (see the module doc).

    Args:
        inputs: :class:`MapInputs`.
        faces: ``(nF * 4**levels, 3) int`` the fine faces (``Upsampler.faces``).
        out: the output folder.
        staging: the staging folder (default: hidden in ``out``; see :class:`MapSequence`).

    Raises :class:`MeshError` for UVs outside 0..1 or a UV map that covers no texel,
    :class:`BakeError` for a folder that cannot be written.  Logs the share of texels covered
    twice (overlapping islands) and keeps it in :attr:`report`.
    """

    def __init__(self, inputs: MapInputs, faces: np.ndarray, out: str | os.PathLike[str], *,
                 staging: str | os.PathLike[str] | None = None) -> None:
        t0 = time.perf_counter()
        self.inputs = inputs
        spec = self.spec = inputs.spec
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        nF = np.shape(inputs.base_corner_uv)[0]
        if self.faces.shape != (nF * 4 ** int(inputs.levels), 3):
            raise ValueError(f"fine faces {self.faces.shape} do not fit {nF} base faces at {inputs.levels} levels")
        check_uv_range(inputs.base_corner_uv, f"UV map '{inputs.uv_name}'", resolution=spec.resolution)
        fine_uv = fine_corner_uvs(inputs.base_corner_uv, inputs.levels)
        r = self.raster = rasterise(fine_uv, spec.resolution)
        if r.n_covered == 0:
            raise MeshError(f"UV map '{inputs.uv_name}' covers no texel of a {spec.resolution} x {spec.resolution} map "
                            f"({r.n_degenerate} of its faces have zero UV area): unwrap the mesh")
        self.dst, self.src = margin_index(r.mask(), spec.margin)
        self._build_weights(fine_uv)
        del fine_uv
        self.inverse = None
        if "normal" in spec.maps and inputs.frames is not None:
            self.inverse = fine_inverse_frames(inputs.frames, inputs.levels)
        self.files = MapSequence(out, inputs.object_name, spec.maps, staging=staging)
        n_margin = self.dst.size
        del self.dst, self.src
        self.report = {
            "texels_covered": r.n_covered,
            "coverage_share": r.n_covered / spec.resolution**2,
            "overlap_share": r.overlap_share,
            "texels_margin": int(n_margin),
            "degenerate_uv_faces": r.n_degenerate,
            "setup_s": time.perf_counter() - t0,
        }
        self.files.write_json(self.files.staging / STAGED_SIDECAR, self.sidecar([]))  # for finish()
        if r.n_twice:
            log.warning("UV map '%s' of '%s': %.2f%% of the covered texels are covered by more than one face "
                        "(overlapping islands); the lowest-numbered face's value is kept there",
                        inputs.uv_name, inputs.object_name, 100 * r.overlap_share)

    def _build_weights(self, fine_uv: np.ndarray) -> None:
        """The per-frame work as two sparse ``(R*R, .)`` interpolation matrices sharing their rows.

        Row ``t`` of an image holds the 3 barycentric weights of the fine triangle covering
        texel ``t`` over the fine vertices (:attr:`W_vertex`, for the height) or over the fine
        corners (:attr:`W_corner`, for the tangent-space normals, which are per corner at
        seams); the background has no entry.  A margin texel takes the triangle of its nearest
        covered texel: within :data:`EXTRAPOLATE` pixels of the island (every texel a bilinear
        sample inside the island can reach) with the texel's own barycentrics in it, i.e. the
        triangle's linear function continued across the island's border, so a sample on a seam
        reads the surface's value from both sides (measured on the demo's Smart UV ball at
        2048: 4.4% of the amplitude RMS across seams with the plain nearest-texel copy, see
        ``docs/performance.md``, Wrinkle maps); farther out it copies the nearest texel (Blender's *Extend*).
        A frame is then one sparse product per map straight into image order (the normal map at
        2048 x 2048, 3.4M covered texels, two runs a minute apart, load 2-5: 0.75 s with row
        gathers (0.40 s), strided normalisation (0.20 s) and a scatter into the image (0.15 s),
        0.20 s with three per-component products (0.11 s), then contiguous normalisation and
        encoding).
        """
        r = self.raster
        R = self.spec.resolution
        R2 = R * R
        rows, tri, w = r.texels, r.tri, r.bary  # int32 texels: R * R < 2**31 for R <= 16384
        if self.dst.size:
            k = np.searchsorted(r.texels, self.src)  # the covered texel each margin texel copies
            mtri, mw = r.tri[k], r.bary[k].astype(np.float64)
            dy, dx = np.divmod(self.dst.astype(np.int64), R)
            sy, sx = np.divmod(self.src.astype(np.int64), R)
            near = (dy - sy) ** 2 + (dx - sx) ** 2 <= EXTRAPOLATE**2
            p = (np.stack([dx[near], dy[near]], axis=1) + 0.5) / R
            mw[near] = _barycentric(fine_uv[mtri[near]], p)
            rows = np.concatenate([rows, self.dst.astype(rows.dtype)])
            tri = np.concatenate([tri, mtri])
            w = np.concatenate([w, mw.astype(np.float32)])
            order = np.argsort(rows, kind="stable")
            rows, tri, w = rows[order], tri[order], w[order]
        idt = np.int32 if 3 * rows.size < 2**31 else np.int64
        has = np.zeros(R2, dtype=idt)
        has[rows] = 3
        indptr = np.zeros(R2 + 1, dtype=idt)
        np.cumsum(has, out=indptr[1:])
        self._empty = (has == 0).astype(np.float32)  # 1 on background texels (no triangle, no margin)
        del has
        data = np.ascontiguousarray(w).ravel()
        tri = tri.astype(np.int64)
        vert = self.faces[tri].astype(idt).ravel()
        corner = (3 * tri[:, None] + np.arange(3)).astype(idt).ravel()
        del tri, rows
        nV = int(self.faces.max()) + 1
        self.W_vertex = sp.csr_matrix((data, vert, indptr), shape=(R2, nV))
        self.W_corner = sp.csr_matrix((data, corner, indptr), shape=(R2, 3 * self.faces.shape[0]))
        self.raster = None  # its per-texel arrays are in the matrices now (and were most of the memory)

    # --- one frame ----------------------------------------------------------------------------
    def height_image(self, fr: Any) -> np.ndarray:
        """``(R, R) float32`` height map of frame ``fr`` (bottom row first), margin filled."""
        k = np.float32(self.inputs.scale * self.inputs.unit_scale)
        h = np.asarray(fr.z).real.astype(np.float32) * k
        R = self.spec.resolution
        return (self.W_vertex @ h).reshape(R, R)

    def normal_image(self, fr: Any, frames: CornerFrames | None = None) -> np.ndarray:
        """``(R, R, 3) uint8|uint16`` normal map of frame ``fr`` (bottom row first), margin filled.

        ``frames``: this frame's base tangent frames (a deforming base); default the static ones.
        """
        inv = fine_inverse_frames(frames, self.inputs.levels) if frames is not None else self.inverse
        if inv is None:
            raise ValueError("a normal map needs the base mesh's tangent frames (MapInputs.frames or frames=)")
        P = np.asarray(fr.positions, dtype=np.float64)
        disp = P + (self.inputs.scale * np.asarray(fr.z).real)[:, None] * np.asarray(fr.normals, dtype=np.float64)
        n_v = vertex_normals(disp, self.faces)
        ts_c = to_tangent_space(inv, n_v[self.faces.ravel()]).T.copy()  # (3, nC) float32
        # one contiguous product per component: 2x faster than one (nC, 3) product and the
        # strided (n, 3) arithmetic after it (measured at 2048 x 2048, docs/performance.md)
        x, y, z = (self.W_corner @ c for c in ts_c)
        z += self._empty  # the background gets the flat normal (0, 0, 1)
        top = 255.0 if self.spec.normal_depth == 8 else 65535.0
        k = x * x
        k += y * y
        k += z * z
        np.sqrt(k, out=k)
        np.maximum(k, np.float32(1e-12), out=k)
        np.divide(np.float32(0.5 * top), k, out=k)  # normalise and scale to the code range at once
        if self.spec.normal_convention == "DIRECTX":
            y *= -1.0
        R = self.spec.resolution
        code = np.empty((R * R, 3), dtype=np.uint8 if self.spec.normal_depth == 8 else np.uint16)
        for d, c in enumerate((x, y, z)):
            c *= k
            c += np.float32(0.5 * top)
            code[:, d] = np.rint(c, out=c)
        return code.reshape(R, R, 3)

    def write_frame(self, frame: int, fr: Any, frames: CornerFrames | None = None) -> list[Path]:
        """Stage the maps of scene frame ``frame`` from its upsampled result ``fr``.

        The bake-loop hook: ``fr`` has ``positions (nV', 3)``, ``normals (nV', 3)`` (the
        un-wrinkled fine surface) and ``z (nV',) complex`` (``solver.upsample.UpsampledFrame``);
        ``frames`` are this frame's base tangent frames for a deforming base.  Returns the staged
        files.  Raises :class:`BakeError` when a file cannot be written (nothing partial stays).
        """
        out = []
        if "height" in self.spec.maps:
            out.append(self.files.write("height", frame, write_exr, self.height_image(fr),
                                        half=self.spec.height_precision == "HALF"))
        if "normal" in self.spec.maps:
            out.append(self.files.write("normal", frame, write_png, self.normal_image(fr, frames)))
        return out

    # --- the whole sequence ---------------------------------------------------------------------
    def sidecar(self, frames: list[int]) -> dict[str, Any]:
        """The JSON sidecar's fields (without ``files``, which :meth:`commit` adds)."""
        i, s = self.inputs, self.spec
        return {
            "format": "cwf-wrinkle-maps", "version": 1, "object": i.object_name, "uv_map": i.uv_name,
            "frames": frames, "frame_start": min(frames, default=None), "frame_end": max(frames, default=None),
            "resolution": s.resolution, "maps": list(s.maps), "margin": s.margin, "levels": int(i.levels),
            "scale": float(i.scale), "units": "scene", "unit_scale": float(i.unit_scale),
            "height": {"encoding": "EXR Y " + ("float16" if s.height_precision == "HALF" else "float32"),
                       "meaning": "signed displacement along the surface normal, scene units (midlevel 0)"},
            "normal": {"encoding": f"PNG RGB {s.normal_depth}-bit, (n + 1) / 2", "space": "tangent (MikkTSpace)",
                       "convention": s.normal_convention, "green": "+Y" if s.normal_convention == "OPENGL" else "-Y"},
            "overlap_share": self.report["overlap_share"], "coverage_share": self.report["coverage_share"],
            **i.meta,
        }

    def commit(self, frames: list[int]) -> list[Path]:
        """Write the sidecar and swap the staged sequence in (see :meth:`MapSequence.commit`)."""
        frames = sorted(int(f) for f in frames)
        return self.files.commit(frames, self.sidecar(frames))

    def discard(self) -> None:
        self.files.discard()


def write_frames(
    baker: MapBaker,
    upsampler: Any,
    coarse_frames: Iterable[tuple[np.ndarray, np.ndarray]],
    scene_frames: Sequence[int],
    *,
    positions: Iterable[np.ndarray] | None = None,
    frames: Sequence[CornerFrames] | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> None:
    """Stage the maps of every frame: the bake loop of a MAPS bake (one process, the UI's worker,
    a farm chunk, a Dask task), the per-frame hook :meth:`MapBaker.write_frame` on each.

    ``coarse_frames``: one coarse ``(omega (nE,), z (nV,))`` per scene frame of ``scene_frames``;
    ``positions``: a deforming base's coarse positions ``(nV, 3)`` per frame, and ``frames`` its
    tangent frames per frame (None: the static ones of the baker's inputs).  ``workers > 1``:
    worker processes upsample and write the frames themselves (``bake_pool.iter_maps``; the
    baker, built once here, is inherited by them), in any order, the same bytes.
    ``progress(done, n)`` after each frame; ``cancel()`` returning True raises
    :class:`BakeCancelled`.  The staged frames of a failed or cancelled loop stay: the caller
    discards them (a farm chunk's staging is shared with other chunks).
    """
    from .. import bake_pool
    from ..fine_positions import tick

    scene_frames = [int(f) for f in scene_frames]
    n = len(scene_frames)
    pos = iter(positions) if positions is not None else None
    items = (
        (f, np.asarray(om), np.asarray(z), None if pos is None else np.asarray(next(pos)),
         None if frames is None else frames[i])
        for i, (f, (om, z)) in enumerate(zip(scene_frames, coarse_frames, strict=True))
    )
    if int(workers) > 1:
        done: Iterable[Any] = bake_pool.iter_maps(upsampler, baker, items, processes=int(workers))
    else:
        done = (baker.write_frame(f, upsampler.frame(om, z, V), cf) for f, om, z, V, cf in items)
    for _ in tick(done, n, progress, cancel):
        pass


#: the sidecar fields a baker leaves in its staging folder, for :func:`finish`
STAGED_SIDECAR = ".sidecar.json"


def finish(out: str | os.PathLike[str], object_name: str, maps: tuple[str, ...], frames: list[int], *,
           staging: str | os.PathLike[str] | None = None, keep: str | os.PathLike[str] | None = None) -> list[Path]:
    """Commit a staged sequence without building a baker (every bake's commit: one process, the UI's
    worker, farm chunks, Dask tasks): checks every frame's files, writes the sidecar (from the
    fields the first baker staged) and swaps the sequence in (:meth:`MapSequence.commit`, ``keep``
    as there).  Raises :class:`BakeError` naming the missing files while frames are missing."""
    import json

    seq = MapSequence(out, object_name, maps, staging=staging)
    try:
        doc = json.loads((seq.staging / STAGED_SIDECAR).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BakeError(f"No staged map bake of '{object_name}' in {seq.staging}: {exc}") from exc
    frames = sorted(int(f) for f in frames)
    doc.update(frames=frames, frame_start=min(frames), frame_end=max(frames))
    return seq.commit(frames, doc, keep=keep)


def unfinish(out: str | os.PathLike[str], object_name: str, maps: tuple[str, ...], *,
             staging: str | os.PathLike[str], keep: str | os.PathLike[str]) -> None:
    """Undo :func:`finish` with ``keep`` (:meth:`MapSequence.uncommit`)."""
    MapSequence(out, object_name, maps, staging=staging).uncommit(keep)


def frame_files(staging: str | os.PathLike[str], object_name: str, maps: tuple[str, ...], frame: int) -> list[Path]:
    """The staged files of scene frame ``frame`` (in ``maps`` order)."""
    return [Path(staging) / map_file_name(object_name, k, frame) for k in maps]
