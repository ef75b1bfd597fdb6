"""Bakes and solves cut into independent pieces that any render farm (or Dask) can run.

A *bake job* is a folder (``<cache>/<Name>.cwfbake/``) written once by :func:`prepare_bake`:

- ``job.json``: what the cache must hold: the bake's ``bake_request.BakeRequest`` (its frames
  resolved; every chunk, Dask task and the finish read it back, checked field by field), the fine
  vertex count, the object and the fingerprints of its mesh and keyframes at prepare time;
- ``source.npz``: the solved coarse animation (``timeline.SolvedSource`` arrays; a deforming
  base's coarse positions for every baked frame) and the request again, a few MB: all a chunk
  needs, no .blend.  Its hash is in ``job.json``, so a ``job.json`` whose request was changed
  after the prepare is refused, naming the fields;
- ``done/<first>-<last>.json``: one marker per finished chunk with a hash of every frame it wrote.

and a staging cache ``.<Name>.pc2.farm`` beside the final ``<Name>.pc2``: the PC2 file at its full
size (header with the final frame count; frames not yet baked are a sparse hole of zeros).
:func:`bake_chunk` computes frames ``first..last`` and writes them *at their place* with
``os.pwrite``, so chunks run in any order, at the same time, on machines sharing the folder,
and a re-run writes the same bytes again; its marker appears only after its frames are on disk.
:func:`finish_bake` checks that markers cover every frame and that every frame's bytes match its
hash, names the frames that are missing or damaged otherwise, and only then renames the staging
file onto ``<Name>.pc2`` (a previous cache stays until then).  The Blender side
(``cwf_addon.farm``) attaches the Mesh Cache after that, never before.

Frames are computed exactly as a one-process bake computes them
(``fine_positions.iter_fine_positions`` over the same ``Timeline``), and the header is the one
``pc2.PC2Writer`` writes, so the finished file is bit-identical to a one-process bake.

A MAPS bake's job (``request.mode == "MAPS"``) has no staging cache: ``maps.npz`` holds what the
maps are sampled with (``pipeline.maps.MapInputs``: the UV map, the tangent frames, a deforming
base's frames per baked frame; its hash in ``job.json``), each chunk stages its frames' images
in the job's ``maps.staging/`` (``pipeline.maps.bake.write_frames``, the loop of a one-process
bake) and records a hash of each frame's files, and :func:`finish_bake` checks them and swaps the
whole sequence into the maps folder (``pipeline.maps.bake.finish``).  The images of a frame are
the same bytes whichever process wrote them.

A *solve job* (``<Name>.cwfsolve/``): ``payload.npz`` (the solver input of all keyframe pairs,
``solver.worker``'s format) and ``job.json``; :func:`solve_pair` solves one pair into
``pair_<k>.npz`` and :func:`gather_solve` stacks all of them (naming the missing pairs).

No bpy.  Writes are atomic (temporary file + ``os.replace``) except the frames themselves,
which are idempotent.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import threading
import zipfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from . import pc2, settings
from .bake_request import BakeRequest
from .cache_files import MAP_SIDECAR_SUFFIX
from .errors import BakeError, CWFError, SettingError, SolveError, user_errors
from .timeline import Segment, SolvedSource, Timeline, guide_frames

__all__ = [
    "BakeJob", "prepare_bake", "bake_chunk", "check_bake", "finish_bake", "discard_bake", "split_frames",
    "format_frames", "SolveJob", "prepare_solve", "pair_payload", "solve_arrays", "solve_pair", "gather_solve",
    "fine_vertex_count",
]
BAKE_SUFFIX = ".cwfbake"
#: the bake modes a farm or cluster bake can do
FARM_MODES = ("PC2", "MAPS")
#: the arrays every solve payload has (``solver.worker``'s format; ``positions``, a moving base's,
#: is optional)
PAYLOAD_ARRAYS = ("task", "V", "F", "n_frames", "omega", "amp", "z", "face_flag", "has_flag")
SOLVE_SUFFIX = ".cwfsolve"


# --- small helpers ------------------------------------------------------------------------------
def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp.npz")
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def frame_hash(data: bytes | memoryview) -> str:
    """The hash a chunk records for one frame's bytes (BLAKE2b, 16 bytes, hex)."""
    return hashlib.blake2b(data, digest_size=16).hexdigest()


def format_frames(frames: Iterable[int]) -> str:
    """``[1, 2, 3, 7, 9, 10]`` -> ``'1-3, 7, 9-10'``."""
    fs = sorted(set(int(f) for f in frames))
    out: list[str] = []
    i = 0
    while i < len(fs):
        j = i
        while j + 1 < len(fs) and fs[j + 1] == fs[j] + 1:
            j += 1
        out.append(f"{fs[i]}" if i == j else f"{fs[i]}-{fs[j]}")
        i = j + 1
    return ", ".join(out)


def split_frames(first: int, last: int, size: int) -> list[tuple[int, int]]:
    """``first..last`` cut into consecutive ranges of ``size`` frames (the last may be shorter)."""
    if size < 1:
        raise BakeError(f"chunk size must be at least 1 frame, got {size}")
    return [(a, min(a + size - 1, last)) for a in range(first, last + 1, size)]


def _is_name(v: Any) -> bool:
    return isinstance(v, str) and v not in ("", ".", "..") and Path(v).name == v


def _is_count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


def _is_sha256(v: Any) -> bool:
    return isinstance(v, str) and len(v) == 64 and all(c in "0123456789abcdef" for c in v)


#: a ``job.json`` field's check and what it must be (the message of a malformed field)
_FIELDS: dict[str, tuple[Any, str]] = {
    "target": (lambda v: _is_name(v) and v.endswith((".pc2", MAP_SIDECAR_SUFFIX)),
               "the file name of a .pc2 cache or of a maps sidecar"),
    "maps_sha256": (_is_sha256, "a SHA-256 hex digest"),
    "staging": (_is_name, "a file name"),
    "n_verts": (_is_count, "a whole number >= 1"),
    "n_pairs": (_is_count, "a whole number >= 1"),
    "source_sha256": (_is_sha256, "a SHA-256 hex digest"),
    "payload_sha256": (_is_sha256, "a SHA-256 hex digest"),
    "deforming": (lambda v: isinstance(v, bool), "true or false"),
    "object": (lambda v: isinstance(v, str) and v != "", "an object name"),
    "cache_id": (lambda v: isinstance(v, str) and v != "", "a cache id"),
    "fingerprint": (lambda v: v is None or isinstance(v, str), "a fingerprint or null"),
    "keyframes_digest": (lambda v: isinstance(v, str), "a digest"),
    "key_uids": (lambda v: isinstance(v, list) and all(_is_count(u) or u == 0 for u in v), "a list of keyframe ids"),
}


@dataclass(frozen=True)
class _Job:
    """A job folder ``path`` and its ``job.json`` (``meta``), of kind :attr:`KIND`."""

    path: Path
    meta: dict[str, Any]
    KIND: ClassVar[str] = ""
    #: the job format's version (a job of another version is refused: prepare it again)
    VERSION: ClassVar[int] = 1
    ERROR: ClassVar[type[Exception]] = BakeError
    #: the ``job.json`` fields (see ``_FIELDS``) every job of this kind has, checked by :meth:`open`
    FIELDS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Any:
        path = Path(path)
        where = path / "job.json"
        try:
            meta = json.loads(where.read_text())
        except FileNotFoundError:
            raise cls.ERROR(f"{cls.KIND} job file {where} does not exist: run the prepare command first") from None
        except (OSError, ValueError) as exc:
            raise cls.ERROR(f"{cls.KIND} job file {where} cannot be read: {exc}") from exc
        if not isinstance(meta, dict):
            raise cls.ERROR(f"{cls.KIND} job file {where} must hold a JSON object, got a JSON {_json_kind(meta)}: "
                            "run the prepare command again")
        if meta.get("kind") != cls.KIND or meta.get("version") != cls.VERSION:
            raise cls.ERROR(f"{cls.KIND} job file {where} is not of a CWF {cls.KIND} job of version {cls.VERSION} (kind "
                            f"{meta.get('kind')!r}, version {meta.get('version')!r}): run the prepare command again")
        job = cls(path, meta)
        job.require(*cls.FIELDS)
        return job

    def require(self, *keys: str) -> None:
        """Refuse a ``job.json`` without the fields ``keys`` or with one malformed (see ``_FIELDS``),
        naming it (the Blender side requires the fields it added, ``object`` and so on)."""
        where = self.path / "job.json"
        for key in keys:
            ok, what = _FIELDS[key]
            if key not in self.meta:
                raise self.ERROR(f"{self.KIND} job file {where} has no field {key!r}: run the prepare command again")
            if not ok(self.meta[key]):
                raise self.ERROR(f"{self.KIND} job file {where}: field {key!r} must be {what}, got {self.meta[key]!r}: "
                                 "run the prepare command again")


def _json_kind(value: Any) -> str:
    """``'list'``, ``'string'``, ...: what a JSON value is, for a message."""
    return {list: "list", str: "string", int: "number", float: "number", bool: "boolean"}.get(type(value), "null")


@contextlib.contextmanager
def _checked_npz(where: Path, sha256: str, error: type[Exception], kind: str) -> Iterator[Any]:
    """The arrays of ``where`` read from exactly the bytes the prepare wrote (their SHA-256 is
    ``sha256``), parsed from those bytes; a missing, changed, truncated or incomplete file raises
    ``error`` naming it (and the missing array)."""
    try:
        data = where.read_bytes()
    except OSError as exc:
        raise error(f"cannot read {where}: {exc.strerror}: prepare the {kind} again") from exc
    if hashlib.sha256(data).hexdigest() != sha256:
        raise error(f"{where} changed since the {kind} was prepared (its hash differs from job.json's): "
                    f"prepare it again")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as d:
            yield d
    except CWFError:
        raise
    except KeyError as exc:  # numpy: "<name> is not a file in the archive"
        name = str(exc.args[0]).split(" is not a file")[0]
        raise error(f"{where} has no array {name!r}: prepare the {kind} again") from exc
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        raise error(f"{where} cannot be read ({exc}): prepare the {kind} again") from exc


def fine_vertex_count(V: np.ndarray, F: np.ndarray, levels: int) -> int:
    """Vertices after ``levels`` Loop subdivisions of triangles ``F``: each level adds one per
    edge (``nV + nE``), doubles the edges and adds three per face (``2 nE + 3 nF``), and
    quadruples the faces."""
    F = np.asarray(F, dtype=np.int64)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    nV, nE, nF = int(np.asarray(V).shape[0]), int(np.unique(e, axis=0).shape[0]), int(F.shape[0])
    for _ in range(int(levels)):
        nV, nE, nF = nV + nE, 2 * nE + 3 * nF, 4 * nF
    return nV


# --- bake jobs ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class BakeJob(_Job):
    """A prepared bake (see the module doc); ``path`` is the job folder."""

    #: the checked request of ``job.json`` (set by :meth:`open`)
    request: BakeRequest = BakeRequest()
    KIND: ClassVar[str] = "bake"
    VERSION: ClassVar[int] = 3  # 2: the bake request in job.json and source.npz; 3: its map fields, MAPS jobs
    FIELDS: ClassVar[tuple[str, ...]] = ("target", "staging", "n_verts", "source_sha256", "deforming")

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> BakeJob:
        """The job in folder ``path``, its request checked (a malformed or out-of-domain field is
        refused naming it; a request that is not a PC2 bake of resolved frames too)."""
        job = super().open(path)
        where = f"bake job file {job.path / 'job.json'}"
        request = BakeRequest.from_json(job.meta.get("request"), where)
        if request.mode not in FARM_MODES or request.frames is None:
            raise BakeError(f"{where}: a farm bake is a PC2 or MAPS bake of given frames, got mode {request.mode!r}, "
                            f"frames {request.frames!r}: run the prepare command again")
        job = replace(job, request=request)
        if job.maps:
            job.require("maps_sha256")
        return job

    @property
    def maps(self) -> bool:
        """A MAPS bake (staged images, no staging cache)."""
        return self.request.mode == "MAPS"

    @property
    def target(self) -> Path:
        """The final cache, or the maps' sidecar."""
        return self.path.parent / self.meta["target"]

    @property
    def staging(self) -> Path:
        """The staging cache beside the target, or the maps' staging folder in the job."""
        return (self.path if self.maps else self.path.parent) / self.meta["staging"]

    @property
    def previous(self) -> Path:
        """Where a finish that keeps its job puts the cache (the maps) it replaces (see :func:`finish_bake`)."""
        return self.path / ("previous.maps" if self.maps else "previous.pc2")

    def map_inputs(self) -> tuple[Any, list[Any] | None]:
        """``(MapInputs, tangent frames per baked frame or None)`` of a MAPS job, from exactly the
        ``maps.npz`` bytes prepared (else :class:`BakeError`)."""
        from .maps import MapInputs

        where = self.path / "maps.npz"
        with _checked_npz(where, self.meta["maps_sha256"], BakeError, "bake") as d:
            try:
                inputs, frames = MapInputs.from_npz(d), MapInputs.frames_from_npz(d)
            except (TypeError, ValueError, CWFError) as exc:  # a malformed head or arrays
                raise BakeError(f"{where} cannot be read ({exc}): prepare the bake again") from exc
        if frames is not None and len(frames) != self.frame_end - self.frame_start + 1:
            raise BakeError(f"{where} has tangent frames of {len(frames)} frames, the bake has "
                            f"{self.frame_end - self.frame_start + 1}: prepare the bake again")
        return inputs, frames

    @property
    def frame_start(self) -> int:
        return self.request.frames[0]

    @property
    def frame_end(self) -> int:
        return self.request.frames[1]

    @property
    def n_verts(self) -> int:
        return int(self.meta["n_verts"])

    @property
    def header(self) -> pc2.PC2Header:
        n = self.frame_end - self.frame_start + 1
        return pc2.PC2Header(1, self.n_verts, float(self.frame_start), 1.0, n)

    def offset(self, frame: int) -> int:
        return pc2.HEADER_SIZE + (int(frame) - self.frame_start) * self.header.frame_bytes

    def source(self) -> tuple[SolvedSource, np.ndarray | None]:
        """The solved animation and (deforming base) the coarse positions of every baked frame,
        from exactly the ``source.npz`` bytes that were prepared (else :class:`BakeError`): read
        once, checked against the recorded hash, parsed from the same bytes."""
        where = self.path / "source.npz"
        with _checked_npz(where, self.meta["source_sha256"], BakeError, "bake") as d:
            self._check_request(BakeRequest.from_json(json.loads(str(d["request"])), str(where)))
            segs = [
                Segment(int(d["frame_a"][i]), int(d["frame_b"][i]),
                        guide_frames(d[f"z_{i}"], d[f"omega_{i}"], d[f"times_{i}"]))
                for i in range(int(d["frame_a"].shape[0]))
            ]
            positions = d["positions"] if "positions" in d.files else None
            src = SolvedSource(d["V"], d["F"], segs, None, positions is not None)
        if (positions is not None) != self.meta["deforming"]:
            raise BakeError(f"{where} {'has' if positions is not None else 'lacks'} the moving base's positions, but "
                            f"job.json says deforming={self.meta['deforming']}: prepare the bake again")
        return src, positions

    def _check_request(self, prepared: BakeRequest) -> None:
        """Refuse a ``job.json`` whose request is not the one prepared (kept in ``source.npz``)."""
        changed = self.request.differences(prepared)
        if changed:
            was = ", ".join(f"{n} is {getattr(self.request, n)!r}, was {getattr(prepared, n)!r}" for n in changed)
            raise BakeError(f"the bake request in {self.path / 'job.json'} changed since the bake was prepared ({was}): "
                            "prepare it again")


def prepare_bake(
    job_dir: str | os.PathLike[str],
    source: SolvedSource,
    request: BakeRequest,
    *,
    target: str | os.PathLike[str],
    n_verts: int,
    positions: np.ndarray | None = None,
    info: dict[str, Any] | None = None,
    maps: Any = None,
    map_frames: list[Any] | None = None,
) -> BakeJob:
    """Write the job folder and allocate the staging cache (a MAPS bake: its inputs and staging
    folder); returns the job.

    ``request``: a PC2 or MAPS bake of given ``frames`` (checked when it was made); ``target``:
    the final ``.pc2`` or the maps' sidecar (the job folder and a staging cache sit beside it);
    ``n_verts``: fine vertex count of ``request.levels`` levels; ``positions (n_frames, nV, 3)``: a
    deforming base's coarse positions per baked frame; ``maps`` (``pipeline.maps.MapInputs``) and
    ``map_frames`` (its tangent frames per baked frame, or None) of a MAPS bake; ``info``: extra
    JSON fields (the Blender side stores the object name and fingerprints there).  Re-preparing a
    job discards its finished chunks.
    """
    job_dir, target = Path(job_dir), Path(target)
    if request.mode not in FARM_MODES or request.frames is None:
        raise BakeError(f"a farm bake is a PC2 or MAPS bake of given frames, got mode {request.mode!r}, "
                        f"frames {request.frames!r}")
    if (request.mode == "MAPS") != (maps is not None):
        raise BakeError(f"a {request.mode} farm bake {'needs' if maps is None else 'takes no'} map inputs")
    first, last = request.frames
    Timeline(list(source.segments), first, last)  # refuses an empty range or bad segments
    if job_dir.parent != target.parent:
        raise BakeError(f"the bake job {job_dir} must be in the cache's folder {target.parent}")
    job_dir.mkdir(parents=True, exist_ok=True)
    discard_chunks(job_dir)
    _save_npz_atomic(job_dir / "source.npz", _source_arrays(source, request, positions))
    meta = {
        "kind": "bake", "version": BakeJob.VERSION, "target": target.name,
        "staging": "maps.staging" if maps is not None else f".{target.name}.farm",
        "request": request.to_json(), "n_verts": int(n_verts), "deforming": positions is not None,
        "source_sha256": file_digest(job_dir / "source.npz"), **(info or {}),
    }
    job = BakeJob(job_dir, meta, request)
    if maps is not None:
        _stage_maps(job, maps, map_frames)
    else:
        _allocate_cache(job)
    _write_atomic(job_dir / "job.json", json.dumps(job.meta, indent=1).encode())
    return job


def _source_arrays(source: SolvedSource, request: BakeRequest, positions: np.ndarray | None) -> dict[str, np.ndarray]:
    """``source.npz``: the request, the coarse mesh, the solved segments, a moving base's positions."""
    arrays: dict[str, np.ndarray] = {
        "request": np.array(request.canonical()),
        "V": np.asarray(source.V, dtype=np.float64), "F": np.asarray(source.F, dtype=np.int64),
        "frame_a": np.array([s.frame_a for s in source.segments], dtype=np.int64),
        "frame_b": np.array([s.frame_b for s in source.segments], dtype=np.int64),
    }
    for i, s in enumerate(source.segments):
        arrays[f"z_{i}"] = np.asarray(s.frames.z)
        arrays[f"omega_{i}"] = np.asarray(s.frames.omega)
        arrays[f"times_{i}"] = np.asarray(s.frames.times)
    if positions is not None:
        arrays["positions"] = np.asarray(positions, dtype=np.float64)
    return arrays


def _allocate_cache(job: BakeJob) -> None:
    """The staging cache at its full size (frames not yet baked are a sparse hole of zeros)."""
    header = job.header
    try:
        with open(job.staging, "wb") as fh:
            fh.write(header.pack())
            fh.truncate(header.file_size)  # sparse where the filesystem allows: no frame is written yet
    except OSError as exc:
        job.staging.unlink(missing_ok=True)
        raise BakeError(f"cannot allocate the cache {job.staging} ({header.file_size:,} bytes): {exc.strerror}") from exc


def _stage_maps(job: BakeJob, maps: Any, map_frames: list[Any] | None) -> None:
    """A MAPS job's ``maps.npz`` (its hash into ``job.meta``) and empty staging folder."""
    n = job.frame_end - job.frame_start + 1
    if map_frames is not None and len(map_frames) != n:
        raise BakeError(f"a MAPS farm bake of {n} frames got tangent frames of {len(map_frames)}")
    shutil.rmtree(job.staging, ignore_errors=True)  # a re-prepare starts the frames again
    try:
        job.staging.mkdir(parents=True)
        tmp = job.path / f".maps.{os.getpid()}.tmp.npz"
        maps.save(tmp, map_frames)
        os.replace(tmp, job.path / "maps.npz")
    except OSError as exc:
        raise BakeError(f"cannot write the map inputs into {job.path}: {exc.strerror or exc}") from exc
    job.meta["maps_sha256"] = file_digest(job.path / "maps.npz")


def discard_chunks(job_dir: Path) -> None:
    done = job_dir / "done"
    if done.is_dir():
        for p in done.iterdir():
            p.unlink(missing_ok=True)


def discard_bake(job: BakeJob) -> None:
    """Remove the job folder and its staging cache (the final cache is not touched).

    A chunk still running on a worker (a cancelled Dask task runs to its end) may write its
    marker meanwhile: the folder is first renamed out of its way, so the chunk finds no job
    folder and fails (its result is discarded anyway) instead of refilling the folder while it
    is removed (seen once: an empty ``done/`` left behind by the failing-chunk test).  A MAPS
    job's staged images are in its folder."""
    if not job.maps:
        job.staging.unlink(missing_ok=True)
    _remove_folder(job.path)


def _remove_folder(path: Path) -> None:
    """Remove a job folder, renamed first (see :func:`discard_bake`)."""
    gone = path.with_name(f".{path.name}.discarded-{os.getpid()}-{os.urandom(3).hex()}")
    try:
        os.replace(path, gone)
    except OSError:  # e.g. Windows, a file of it open: remove it in place
        gone = path
    shutil.rmtree(gone, ignore_errors=True)


def discard_solve(job: SolveJob) -> None:
    """Remove a solve job's folder (its payload and pair results), once they are applied and saved."""
    _remove_folder(job.path)


_UPSAMPLERS: dict[tuple, Any] = {}
_UP_LOCK = threading.Lock()


def _upsampler(job: BakeJob, source: SolvedSource) -> Any:
    """One upsampler per job and process (a Dask worker runs many chunks of one job)."""
    key = (str(job.path.resolve()), job.meta["source_sha256"], job.request.levels)
    with _UP_LOCK:
        if key not in _UPSAMPLERS:
            from ..solver.upsample import Upsampler

            _UPSAMPLERS.clear()  # keep one: a fine mesh can be GBs
            with user_errors(BakeError, "cannot upsample on this machine: "):
                _UPSAMPLERS[key] = Upsampler(source.V, source.F, job.request.levels)
        return _UPSAMPLERS[key]


def bake_chunk(
    job_dir: str | os.PathLike[str],
    first: int,
    last: int,
    *,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> dict[str, Any]:
    """Compute frames ``first..last`` of a prepared bake and write them at their place.

    Returns the chunk's marker (also written to ``done/``): ``{"frames": [first, last],
    "hashes": [...], "bytes": n, "host": ..., "pid": ...}``.  ``workers`` (default: the
    request's) > 1 upsamples with local processes (``bake_pool``).  Raises :class:`BakeError` for
    frames outside the job; ``cancel()`` is asked before each frame (True: ``BakeCancelled``; it
    may raise its own error, e.g. ``guards.Interrupt.check``), and no marker is written then.
    """
    from .fine_positions import iter_fine_positions, tick

    job = BakeJob.open(job_dir)
    workers = job.request.workers if workers is None else settings.check("workers", workers)
    first, last = settings.check("frame", first), settings.check("frame", last)  # 1.5 refused, never truncated
    if not job.frame_start <= first <= last <= job.frame_end:
        raise BakeError(
            f"frames {first}-{last} are not inside the prepared bake's frames {job.frame_start}-{job.frame_end}"
        )
    if job.maps:
        return _bake_map_chunk(job, first, last, workers, progress)
    if not job.staging.is_file() or job.staging.stat().st_size != job.header.file_size:
        raise BakeError(f"the staging cache {job.staging} is missing or has the wrong size: run the prepare command again")
    source, positions = job.source()
    up = _upsampler(job, source)
    if int(up.n_vertices) != job.n_verts:
        raise BakeError(f"the upsampler gives {up.n_vertices} fine vertices, the job expects {job.n_verts}")
    timeline = Timeline(list(source.segments), first, last)
    rest = None
    if job.request.offset_only:
        from .fine_positions import fine_rest

        rest = fine_rest(up, Timeline(list(source.segments), job.frame_start, job.frame_end))
    pos = None if positions is None else positions[first - job.frame_start : last - job.frame_start + 1]
    frames = iter_fine_positions(up, timeline, scale=job.request.scale, workers=workers, positions=pos,
                                 offset_rest=rest)
    hashes = []
    fd = os.open(job.staging, os.O_WRONLY)
    try:
        for k, P in enumerate(tick(frames, last - first + 1, progress, cancel)):
            data = np.ascontiguousarray(P, dtype="<f4")
            if not np.isfinite(data).all():
                bad = int(np.flatnonzero(~np.isfinite(data).all(axis=1))[0])
                raise BakeError(f"frame {first + k}: non-finite position at vertex {bad} (is the scale finite?)")
            view = memoryview(data).cast("B")
            _pwrite_all(fd, view, job.offset(first + k))
            hashes.append(frame_hash(view))
        os.fsync(fd)
    except OSError as exc:
        raise BakeError(f"cannot write frames {first}-{last} into {job.staging}: {exc.strerror}") from exc
    finally:
        os.close(fd)
    return _mark_done(job, first, last, hashes, len(hashes) * job.header.frame_bytes)


def _mark_done(job: BakeJob, first: int, last: int, hashes: list[str], n_bytes: int) -> dict[str, Any]:
    """Write a chunk's marker (after its frames are on disk) and return it."""
    marker = {"frames": [first, last], "hashes": hashes, "bytes": int(n_bytes),
              "source_sha256": job.meta["source_sha256"], "host": os.uname().nodename if hasattr(os, "uname") else "",
              "pid": os.getpid()}
    (job.path / "done").mkdir(exist_ok=True)
    _write_atomic(job.path / "done" / f"{first:06d}-{last:06d}.json", json.dumps(marker).encode())
    return marker


_BAKERS: dict[tuple, Any] = {}


def _map_baker(job: BakeJob, inputs: Any, up: Any) -> Any:
    """One map baker per job and process (a Dask worker runs many chunks of one job: the
    rasterisation and weights are built once)."""
    from .maps import MapBaker

    key = (str(job.path.resolve()), job.meta["source_sha256"], job.meta["maps_sha256"])
    with _UP_LOCK:
        if key not in _BAKERS:
            _BAKERS.clear()  # keep one: its matrices are hundreds of MB at 4096 x 4096
            with user_errors(BakeError, "cannot prepare the maps on this machine: "):
                _BAKERS[key] = MapBaker(inputs, up.faces, job.path.parent, staging=job.staging)
        return _BAKERS[key]


def map_frame_hash(job: BakeJob, maps: tuple[str, ...], object_name: str, frame: int) -> str | None:
    """The hash of frame ``frame``'s staged images (in ``maps`` order), None when one is missing."""
    from .maps.bake import frame_files

    h = hashlib.blake2b(digest_size=16)
    for path in frame_files(job.staging, object_name, maps, frame):
        try:
            h.update(path.read_bytes())
        except OSError:
            return None
    return h.hexdigest()


def _bake_map_chunk(job: BakeJob, first: int, last: int, workers: int,
                    progress: Callable[[int, int], None] | None) -> dict[str, Any]:
    """:func:`bake_chunk` of a MAPS job: the frames' images staged in the job's staging folder by
    the loop of a one-process bake, then one hash per frame (its images) in the marker."""
    from .maps.bake import frame_files, write_frames

    if not job.staging.is_dir():
        raise BakeError(f"the maps' staging folder {job.staging} is missing: run the prepare command again")
    source, positions = job.source()
    inputs, frames = job.map_inputs()
    up = _upsampler(job, source)
    if int(up.n_vertices) != job.n_verts:
        raise BakeError(f"the upsampler gives {up.n_vertices} fine vertices, the job expects {job.n_verts}")
    baker = _map_baker(job, inputs, up)
    lo, hi = first - job.frame_start, last - job.frame_start + 1
    write_frames(baker, up, Timeline(list(source.segments), first, last), range(first, last + 1),
                 positions=None if positions is None else positions[lo:hi],
                 frames=None if frames is None else frames[lo:hi], workers=workers, progress=progress)
    hashes = [map_frame_hash(job, inputs.spec.maps, inputs.object_name, f) for f in range(first, last + 1)]
    if None in hashes:
        raise BakeError(f"the maps of frame {first + hashes.index(None)} vanished from {job.staging} while baking")
    n_bytes = sum(p.stat().st_size for f in range(first, last + 1)
                  for p in frame_files(job.staging, inputs.object_name, inputs.spec.maps, f))
    return _mark_done(job, first, last, hashes, n_bytes)


def _pwrite_all(fd: int, data: memoryview, offset: int) -> None:
    while data:
        n = os.pwrite(fd, data, offset)
        data, offset = data[n:], offset + n


def _marker(path: Path, job: BakeJob) -> dict[str, Any] | None:
    """The chunk marker at ``path`` if it is well formed and of this job's source, else None."""
    try:
        m = json.loads(path.read_text())
        a, b = m["frames"]
        ok = (m["source_sha256"] == job.meta["source_sha256"] and all(isinstance(f, int) and not isinstance(f, bool) for f in (a, b))
              and isinstance(m["hashes"], list) and len(m["hashes"]) == b - a + 1
              and all(isinstance(h, str) for h in m["hashes"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return m if ok else None


def check_bake(job: BakeJob, *, verify: bool = True) -> tuple[list[int], list[int]]:
    """``(missing, damaged)`` frames: not covered by a chunk marker / bytes differ from the hash.

    ``verify=False`` only reads the markers (no pass over the cache).
    """
    hashes: dict[int, str] = {}
    done = job.path / "done"
    for p in sorted(done.glob("*.json")) if done.is_dir() else ():
        m = _marker(p, job)
        if m is not None:  # a marker is written atomically; an unreadable or malformed one counts as not there
            a, b = m["frames"]
            hashes.update({a + k: h for k, h in enumerate(m["hashes"])})
    wanted = range(job.frame_start, job.frame_end + 1)
    missing = [f for f in wanted if f not in hashes]
    damaged: list[int] = []
    if job.maps:
        if verify:
            inputs, _ = job.map_inputs()
            damaged = [f for f in wanted if f in hashes
                       and map_frame_hash(job, inputs.spec.maps, inputs.object_name, f) != hashes[f]]
        return missing, damaged
    if verify and job.staging.is_file() and job.staging.stat().st_size == job.header.file_size:
        fb = job.header.frame_bytes
        with open(job.staging, "rb") as fh:
            for f in wanted:
                if f in hashes:
                    fh.seek(job.offset(f))
                    if frame_hash(fh.read(fb)) != hashes[f]:
                        damaged.append(f)
    elif verify:
        damaged = [f for f in wanted if f in hashes]
    return missing, damaged


def finish_bake(
    job: BakeJob, checked: tuple[list[int], list[int]] | None = None, *, keep: bool = False,
) -> Path | list[Path]:
    """Check every frame (:func:`check_bake`, or its result ``checked``) and rename the staging
    cache onto the target (a MAPS job: swap the staged sequence into the maps folder).

    Raises :class:`BakeError` naming the missing or damaged frames (nothing renamed, the job
    kept so the chunks can be re-run).  Returns the final cache path (a MAPS job: the sequence's
    files, sidecar last).  ``keep``: a cache already at the target is moved into the job folder
    first (``previous.pc2``; the previous maps into ``previous.maps/``), so that
    :func:`unfinish_bake` can put everything back until the job is discarded.
    """
    if not (job.staging.is_dir() if job.maps else job.staging.is_file()):
        raise BakeError(f"the staging {'folder' if job.maps else 'cache'} {job.staging} is missing: "
                        "run the prepare command again")
    missing, damaged = checked if checked is not None else check_bake(job)
    if missing or damaged:
        parts = []
        if missing:
            parts.append(f"frames {format_frames(missing)} are missing")
        if damaged:
            parts.append(f"frames {format_frames(damaged)} do not match what their chunk wrote")
        raise BakeError(
            f"the bake of {job.target.name} is incomplete: {'; '.join(parts)}: run bake-chunk for them, then finish again"
        )
    if job.maps:
        from .maps.bake import finish

        inputs, _ = job.map_inputs()
        return finish(job.path.parent, inputs.object_name, inputs.spec.maps, list(range(job.frame_start, job.frame_end + 1)),
                      staging=job.staging, keep=job.previous if keep else None)
    header = pc2.read_pc2_header(job.staging)
    if header != job.header:
        raise BakeError(f"the staging cache {job.staging} has header {header}, expected {job.header}")
    with open(job.staging, "rb") as fh:
        os.fsync(fh.fileno())
    if keep and job.target.exists():
        os.replace(job.target, job.previous)
    os.replace(job.staging, job.target)
    return job.target


def unfinish_bake(job: BakeJob) -> None:
    """Undo :func:`finish_bake` with ``keep``: the cache back to the staging file and a cache it
    replaced back to the target, so the job can be finished again (nothing else of the job moved;
    a MAPS job: the sequence back into its staging folder, the previous maps back in place)."""
    if job.maps:
        from .maps.bake import unfinish

        inputs, _ = job.map_inputs()
        unfinish(job.path.parent, inputs.object_name, inputs.spec.maps, staging=job.staging, keep=job.previous)
        return
    if job.target.exists() and not job.staging.exists():
        os.replace(job.target, job.staging)
    if job.previous.exists():
        os.replace(job.previous, job.target)


# --- solve jobs ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class SolveJob(_Job):
    """A prepared solve: ``payload.npz`` (all pairs) and ``job.json`` in ``path``."""

    KIND: ClassVar[str] = "solve"
    ERROR: ClassVar[type[Exception]] = SolveError
    FIELDS: ClassVar[tuple[str, ...]] = ("n_pairs", "payload_sha256")

    @property
    def n_pairs(self) -> int:
        return int(self.meta["n_pairs"])

    def pair_path(self, k: int) -> Path:
        return self.path / f"pair_{int(k):04d}.npz"

    def payload(self) -> dict[str, np.ndarray]:
        """The solver input of every pair from exactly the ``payload.npz`` bytes prepared (their
        hash is in ``job.json``), its arrays and its guide frames checked (a malformed or changed
        payload is refused naming what is wrong, before any solving)."""
        where = self.path / "payload.npz"
        with _checked_npz(where, self.meta["payload_sha256"], SolveError, "solve") as d:
            payload = {key: d[key] for key in d.files}
        lacking = [key for key in PAYLOAD_ARRAYS if key not in payload]
        if lacking:
            raise SolveError(f"{where} has no array {', '.join(map(repr, lacking))}: prepare the solve again")
        try:
            settings.check("guide_frames", payload["n_frames"].item() if payload["n_frames"].size == 1 else None)
        except SettingError as exc:
            raise SolveError(f"{where}: {exc}: prepare the solve again") from None
        n_keys = int(np.asarray(payload["omega"]).shape[0])
        if n_keys != self.n_pairs + 1:
            raise SolveError(f"{where} holds {n_keys} keyframes, but job.json says {self.n_pairs} pairs: "
                             "prepare the solve again")
        return payload


def prepare_solve(job_dir: str | os.PathLike[str], payload: dict[str, np.ndarray], info: dict[str, Any] | None = None) -> SolveJob:
    """Write a solve job for ``payload`` (``solver.worker`` format, K >= 2 keyframes)."""
    job_dir = Path(job_dir)
    n_pairs = int(np.asarray(payload["omega"]).shape[0]) - 1
    if n_pairs < 1:
        raise SolveError(f"a solve needs at least two keyframes, the payload has {n_pairs + 1}")
    job_dir.mkdir(parents=True, exist_ok=True)
    for p in job_dir.glob("pair_*.npz"):
        p.unlink()
    _save_npz_atomic(job_dir / "payload.npz", {k: np.asarray(v) for k, v in payload.items()})
    meta = {"kind": "solve", "version": SolveJob.VERSION, "n_pairs": n_pairs,
            "payload_sha256": file_digest(job_dir / "payload.npz"), **(info or {})}
    _write_atomic(job_dir / "job.json", json.dumps(meta, indent=1).encode())
    return SolveJob(job_dir, meta)


def pair_payload(payload: dict[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
    """The solver input of keyframe pair ``k`` (0-based) alone: keyframes ``k, k+1``."""
    sub = {key: payload[key] for key in ("task", "V", "F", "n_frames")}
    for key in ("omega", "amp", "z"):
        sub[key] = np.asarray(payload[key])[k : k + 2]
    for key in ("face_flag", "has_flag", "positions"):
        if key in payload:
            sub[key] = np.asarray(payload[key])[k : k + 1]
    return sub


def solve_arrays(payload: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``solver.worker.solve_segments`` of ``payload`` (one pair's, see :func:`pair_payload`),
    the solver's refusals as :class:`SolveError`: the task a Dask worker runs for a pair."""
    from ..solver.worker import solve_segments

    with user_errors(SolveError, "the solver refused its input: "):
        return {key: np.asarray(v) for key, v in solve_segments(payload).items()}


def solve_pair(job_dir: str | os.PathLike[str], k: int, progress: Callable[..., None] | None = None,
               cancel: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Solve keyframe pair ``k`` (1-based, as the command line counts) into ``pair_<k>.npz``
    (``cancel()``: asked at every Newton iteration, see ``solver.worker.solve_segments``).

    Returns ``{"pair": k, "iterations": n, "energy": e}``.  Same arrays as the pair's part of a
    one-process ``solver.worker.solve_segments`` of the whole payload (each pair is solved on
    its own there too).
    """
    from ..solver.worker import solve_segments

    job = SolveJob.open(job_dir)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= int(k) <= job.n_pairs:
        raise SolveError(f"pair {k} is not in 1..{job.n_pairs} (the job has {job.n_pairs} keyframe pairs)")
    payload = job.payload()
    try:
        res = solve_segments(pair_payload(payload, int(k) - 1), progress, cancel)
    except ValueError as exc:
        raise SolveError(f"the solver refused pair {k}: {exc}") from exc
    res = {key: np.asarray(v) for key, v in res.items()}
    res["payload_sha256"] = np.array(job.meta["payload_sha256"])
    _save_npz_atomic(job.pair_path(k), res)
    return {"pair": int(k), "iterations": int(res["iterations"][0]), "energy": float(res["energy"][0])}


def gather_solve(job: SolveJob) -> dict[str, np.ndarray]:
    """All pair results stacked as one ``solve_segments`` result; :class:`SolveError` naming
    the pairs that are missing (or were solved for another payload)."""
    missing, parts = [], []
    for k in range(1, job.n_pairs + 1):
        p = job.pair_path(k)
        if not p.is_file():
            missing.append(k)
            continue
        try:
            with np.load(p, allow_pickle=False) as d:
                if str(d["payload_sha256"]) != job.meta["payload_sha256"]:
                    missing.append(k)
                    continue
                parts.append({key: d[key] for key in d.files if key != "payload_sha256"})
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):  # written atomically: damaged = not there
            missing.append(k)
    if missing:
        raise SolveError(
            f"the solve is incomplete: keyframe pair(s) {format_frames(missing)} of {job.n_pairs} have no result: "
            "run solve-pair for them, then apply again"
        )
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
