"""Reading and writing the authors' example format (their example folders).

An example folder holds ``mesh.obj``, ``amp.txt`` (one value a line), ``omega.txt`` (one value a
line, edges in ``TriMesh.E`` order; two values a line are half-edge values and
``omega = (c0 - c1)/2``), ``zvals.txt`` ("re im" a line) and ``data.json`` (settings and the
edit).  When ``zvals.txt`` is present the amplitude is ``|z|``; when it is missing, z is
rounded from ``(omega, amp)`` with the global eigenproblem (as the authors' CLI does).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .editing import Region
from .keyframe import Keyframe
from .knoppel import round_phase_global
from .mesh import TriMesh

__all__ = [
    "read_obj",
    "write_obj",
    "Settings",
    "Example",
    "load_example",
    "read_vector",
    "read_omega",
    "read_zvals",
    "write_zvals",
    "write_omega",
    "write_amp",
    "region_from_json",
]


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read ``v`` and ``f`` lines of a Wavefront OBJ.

    Faces may be written ``a``, ``a/b``, ``a//c`` or ``a/b/c``; indices are 1-based (negative
    ones count from the end).  Other lines are ignored.

    Returns:
        ``V (nV, 3) float64``, ``F (nF, 3) int64`` (0-based).
    Raises:
        ValueError: a face that is not a triangle, a malformed line, or an index out of range
            (the message names the file and line).
    """
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            tag = parts[0]
            if tag == "v":
                try:
                    verts.append([float(t) for t in parts[1:4]])
                except ValueError as err:
                    raise ValueError(f"{path}:{lineno}: bad vertex line {line.strip()!r}") from err
                if len(verts[-1]) != 3:
                    raise ValueError(f"{path}:{lineno}: vertex needs 3 coordinates: {line.strip()!r}")
            elif tag == "f":
                toks = parts[1:]
                if len(toks) != 3:
                    raise ValueError(
                        f"{path}:{lineno}: face {len(faces)} has {len(toks)} vertices; only triangles "
                        "are supported (triangulate the mesh first)"
                    )
                try:
                    idx = [int(t.split("/")[0]) for t in toks]
                except ValueError as err:
                    raise ValueError(f"{path}:{lineno}: bad face line {line.strip()!r}") from err
                n = len(verts)
                idx = [i - 1 if i > 0 else n + i for i in idx]
                if any(i < 0 for i in idx) or 0 in [int(t.split("/")[0]) for t in toks]:
                    raise ValueError(f"{path}:{lineno}: face index 0 or out of range: {line.strip()!r}")
                faces.append(idx)
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if F.size and F.max() >= V.shape[0]:
        bad = int(np.flatnonzero((F >= V.shape[0]).any(axis=1))[0])
        raise ValueError(f"{path}: face {bad} indexes vertex {int(F[bad].max()) + 1} but there are {V.shape[0]} vertices")
    return V, F


def write_obj(path: str | os.PathLike, V: np.ndarray, F: np.ndarray) -> None:
    """Write ``V (nV,3)``, ``F (nF,3)`` (0-based) as an OBJ with 1-based faces."""
    with open(path, "w", encoding="utf-8") as fh:
        np.savetxt(fh, np.asarray(V, dtype=np.float64), fmt="v %.17g %.17g %.17g")
        np.savetxt(fh, np.asarray(F, dtype=np.int64) + 1, fmt="f %d %d %d")


def _load_table(path: str | os.PathLike, what: str) -> np.ndarray:
    try:
        arr = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise ValueError(f"{path}: cannot parse {what}: {err}") from err
    bad = ~np.isfinite(arr)
    if bad.any():
        r = int(np.flatnonzero(bad.any(axis=1))[0])
        raise ValueError(f"{path}: {what} has NaN or infinite values (first on line {r + 1})")
    return arr


def read_vector(path: str | os.PathLike, n: int | None = None, what: str = "values") -> np.ndarray:
    """One value a line -> ``(n,) float64``; checks the count when ``n`` is given."""
    arr = _load_table(path, what)
    if arr.shape[1] != 1:
        raise ValueError(f"{path}: expected one {what[:-1] if what.endswith('s') else what} a line, got {arr.shape[1]} columns")
    v = arr[:, 0]
    if n is not None and v.size != n:
        raise ValueError(f"{path}: {v.size} {what} but the mesh needs {n}")
    return v


def read_omega(path: str | os.PathLike, n_edges: int | None = None) -> np.ndarray:
    """``omega.txt`` -> ``(nE,)``; two columns are half-edge values, ``omega = (c0 - c1)/2``."""
    arr = _load_table(path, "omega values")
    if arr.shape[1] == 1:
        w = arr[:, 0]
    elif arr.shape[1] == 2:
        w = 0.5 * (arr[:, 0] - arr[:, 1])
    else:
        raise ValueError(f"{path}: omega needs 1 or 2 values a line, got {arr.shape[1]}")
    if n_edges is not None and w.size != n_edges:
        raise ValueError(f"{path}: {w.size} omega values but the mesh has {n_edges} edges")
    return w


def read_zvals(path: str | os.PathLike, n_verts: int | None = None) -> np.ndarray:
    """``zvals.txt`` ("re im" a line) -> ``(nV,) complex128``."""
    arr = _load_table(path, "z values")
    if arr.shape[1] != 2:
        raise ValueError(f"{path}: z needs 2 values (re im) a line, got {arr.shape[1]}")
    z = arr[:, 0] + 1j * arr[:, 1]
    if n_verts is not None and z.size != n_verts:
        raise ValueError(f"{path}: {z.size} z values but the mesh has {n_verts} vertices")
    return z


def write_zvals(path: str | os.PathLike, z: np.ndarray) -> None:
    """Write ``z (nV,) complex`` as "re im" a line (17 significant digits, round-trips)."""
    z = np.asarray(z, dtype=np.complex128).ravel()
    np.savetxt(path, np.stack([z.real, z.imag], axis=1), fmt="%.17g %.17g")


def write_omega(path: str | os.PathLike, omega: np.ndarray) -> None:
    """Write ``omega (nE,)`` one value a line."""
    np.savetxt(path, np.asarray(omega, dtype=np.float64).ravel(), fmt="%.17g")


def write_amp(path: str | os.PathLike, amp: np.ndarray) -> None:
    """Write ``amp (nV,)`` one value a line."""
    np.savetxt(path, np.asarray(amp, dtype=np.float64).ravel(), fmt="%.17g")


@dataclass
class Settings:
    """Run settings of an example (``data.json``).

    Attributes:
        num_frame: total guide frames N+1, keyframes included.
        amp_ratio: lambda_u (``spatial_ratio.amp_ratio``).  knoppel_ratio: lambda_c.
        edge_ratio: read, unused by the method.  upsampled_times: subdivision levels.
        wrinkle_amp_ratio: displacement scale s.  quad_order: read, unused (the authors' current code ignores it).
    """

    num_frame: int = 50
    amp_ratio: float = 1000.0
    knoppel_ratio: float = 1000.0
    edge_ratio: float = 1000.0
    upsampled_times: int = 2
    wrinkle_amp_ratio: float = 1.0
    quad_order: int = 4
    raw: dict = field(default_factory=dict, repr=False)


@dataclass(eq=False)
class Example:
    """An example folder: ``mesh``, first keyframe ``key``, ``settings``, edit ``regions``."""

    folder: str
    mesh: TriMesh
    key: Keyframe
    settings: Settings
    regions: list[Region]

    @property
    def name(self) -> str:
        return os.path.basename(os.path.normpath(self.folder))


def region_from_json(d: dict, *, global_: bool = False, where: str = "region") -> Region:
    """One ``region_local_details`` entry (or ``region_global_details``) -> :class:`Region`."""
    motion = str(d.get("omega_operation_motion", "None"))
    # the local entries spell the key "omega_opereation_value" (sic)
    value = d.get("omega_opereation_value", d.get("omega_operation_value", 0.0))
    value = float(value)
    rot, scale = 0.0, 1.0
    if motion == "Rotate":
        rot = value
    elif motion == "Enlarge":
        scale = value
    elif motion not in ("None", ""):
        raise ValueError(f"{where}: unknown omega_operation_motion {motion!r} (Rotate, Enlarge or None)")
    common = dict(
        rotate_deg=rot,
        freq_scale=scale,
        amp_scale=float(d.get("amp_operation_value", 1.0)),
        couple_amp_freq=bool(d.get("amp_omega_coupling", False)),
    )
    if global_:
        return Region(select_all=True, **common)
    try:
        return Region(
            face_id=int(d["face_id"]),
            radius=int(d.get("effective_radius", 0)),
            dilation=int(d.get("interface_dilation", 0)),
            **common,
        )
    except KeyError as err:
        raise ValueError(f"{where}: missing key {err}") from err


def load_example(folder: str | os.PathLike, *, phase_convention: str = "authors") -> Example:
    """Read an example folder in the authors' format.

    Args:
        folder: path with ``data.json`` (optional; defaults apply) and the files it names.
        phase_convention: global phase of a z rounded because ``zvals.txt`` is missing
            (``"authors"`` as their CLI; see ``knoppel.round_phase_global``).
    """
    folder = os.fspath(folder)
    jpath = os.path.join(folder, "data.json")
    data: dict = {}
    if os.path.exists(jpath):
        with open(jpath, encoding="utf-8") as fh:
            try:
                data = json.load(fh)
            except json.JSONDecodeError as err:
                raise ValueError(f"{jpath}: invalid JSON: {err}") from err

    def path_of(key: str, default: str) -> str:
        return os.path.join(folder, str(data.get(key, default)).lstrip("/"))

    V, F = read_obj(path_of("mesh_name", "mesh.obj"))
    mesh = TriMesh(V, F)
    omega = read_omega(path_of("init_omega", "omega.txt"), mesh.nE)
    zpath = path_of("init_zvls", "zvals.txt")
    if os.path.exists(zpath):
        z = read_zvals(zpath, mesh.nV)
        key = Keyframe.from_z(omega, z)
    else:
        amp = read_vector(path_of("init_amp", "amp.txt"), mesh.nV, "amplitudes")
        z = round_phase_global(mesh, omega, amp, phase_convention=phase_convention)
        key = Keyframe(omega=omega, amp=amp, z=z)
    key.check(mesh)
    ratios = data.get("spatial_ratio", {})
    settings = Settings(
        num_frame=int(data.get("num_frame", 50)),
        amp_ratio=float(ratios.get("amp_ratio", 1000.0)),
        knoppel_ratio=float(ratios.get("knoppel_ratio", 1000.0)),
        edge_ratio=float(ratios.get("edge_ratio", 1000.0)),
        upsampled_times=int(data.get("upsampled_times", 2)),
        wrinkle_amp_ratio=float(data.get("wrinkle_amp_ratio", 1.0)),
        quad_order=int(data.get("quad_order", 4)),
        raw=data,
    )
    if settings.num_frame < 2:
        raise ValueError(f"{jpath}: num_frame must be >= 2 (keyframes included), got {settings.num_frame}")
    glob = data.get("region_global_details", {}) or {}
    if glob.get("select_all", False):
        regions = [region_from_json(glob, global_=True, where=f"{jpath}: region_global_details")]
    else:
        regions = [
            region_from_json(d, where=f"{jpath}: region_local_details[{k}]")
            for k, d in enumerate(data.get("region_local_details", []) or [])
        ]
    return Example(folder=folder, mesh=mesh, key=key, settings=settings, regions=regions)
