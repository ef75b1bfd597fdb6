"""A bake's fine frames in a worker process: what the UI's background bake runs.

A thread in Blender's process shares the interpreter lock with the UI: every panel is drawn by
Python, and the upsampler's long library calls (libigl, scipy) hold the lock, so the UI stalled
for seconds (measured in the real UI: timer gaps up to 7.8 s with a bake thread).  In a separate
process nothing is shared.  The parent writes the bake's input (the checked
``bake_request.BakeRequest`` as JSON, the coarse mesh, one coarse frame per scene frame) to an
``.npz``, the child (``python -c BOOT ext_root in.npz out_dir``) upsamples and displaces every
frame (``fine_positions.iter_fine_positions``) and writes the PC2 file (atomically,
``pc2.PC2Writer``) or the shape-key frames, or stages a MAPS bake's maps
(``pipeline.maps.bake.write_frames``, the inputs the main thread read from the mesh in
``maps.npz``), printing one JSON line per frame.  SIGTERM (cancel) aborts the writer, so no
partial or temporary file is left (the staged maps are removed).  The child gets SIGTERM too when
Blender dies, however it dies (``solver.lifeline``).  A failure in the child arrives whole: its
one line is :attr:`BakeProcess.error` (what the UI reports), a bug's traceback is logged at ERROR.
No bpy, here or in the child.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..solver.lifeline import die_with_parent
from . import pc2, stale_files
from .bake_request import BakeRequest
from .errors import BakeError, is_user_error, user_errors
from .fine_positions import BakeFrames
from .maps import CornerFrames, MapInputs
from .timeline import Timeline
from .worker_process import child_env, python_executable

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent  # the extension folder (pipeline/ and solver/ inside)

# The child loads the extension folder as a bare package (its __init__, which needs bpy, is not
# run), so pipeline's relative imports of solver work.
BOOT = (
    "import sys, types\n"
    "p = types.ModuleType('cwf_pkg'); p.__path__ = [sys.argv[1]]; sys.modules['cwf_pkg'] = p\n"
    "import cwf_pkg.pipeline.bake_process as w\n"
    "sys.exit(w.main(sys.argv[2:]))\n"
)


@dataclass
class MapsWork:
    """A MAPS bake's part of the child's input: the inputs read from the mesh, the folder and the
    staging folder, and a deforming base's tangent frames per frame (or None)."""

    inputs: MapInputs
    folder: Path
    staging: Path
    frames: list[CornerFrames] | None = None


def write_request(
    path: str | os.PathLike[str], request: BakeRequest, timeline: Timeline, V: np.ndarray, F: np.ndarray,
    positions: np.ndarray | None, pc2_path: str | os.PathLike[str] | None, maps: MapsWork | None = None,
) -> None:
    """The child's input file: the checked ``request`` (as JSON), the coarse mesh ``V (nV, 3)``,
    ``F (nF, 3)``, one coarse ``omega (nE,)``, ``z (nV,)`` per scene frame of ``timeline``, a
    deforming base's ``positions (n, nV, 3)`` (or None) and the PC2 file to write (a PC2 bake);
    a MAPS bake's ``maps`` (its inputs go to ``maps.npz`` beside ``path``)."""
    coarse = list(timeline)  # one (omega, z) per scene frame: small, cheap here
    z = np.stack([c[1] for c in coarse]).astype(np.complex128)
    extra = {} if positions is None else {"positions": np.asarray(positions, dtype=np.float64)}
    if maps is not None:
        maps.inputs.save(Path(path).with_name("maps.npz"), maps.frames)
        extra.update(maps_out=np.array(str(maps.folder)), maps_staging=np.array(str(maps.staging)))
    np.savez(path, request=np.array(request.canonical()), V=V, F=F, omega=np.stack([c[0] for c in coarse]),
             z_re=z.real, z_im=z.imag, pc2_path=np.array(str(pc2_path or "")), start=np.array(float(timeline.frame_start)),
             **extra)


def _bake_maps(req: Any, in_path: str, up: Any, omega: np.ndarray, z: np.ndarray, positions: np.ndarray | None,
               out: Path, progress: Any) -> None:
    """The child's MAPS bake: stage every frame's maps (removed again on error or SIGTERM)."""
    from .maps.bake import MapBaker, write_frames

    where = Path(in_path).with_name("maps.npz")
    inputs, frames = MapInputs.load(where), MapInputs.load_frames(where)
    baker = MapBaker(inputs, up.faces, str(req["maps_out"]), staging=str(req["maps_staging"]))
    scene = int(float(req["start"])) + np.arange(omega.shape[0])
    try:
        write_frames(baker, up, zip(omega, z, strict=True), scene, positions=positions, frames=frames,
                     progress=progress)
    except BaseException:
        baker.discard()
        raise
    (out / "maps_report.json").write_text(json.dumps({**baker.report, "n_fine": int(up.n_vertices)}))


def _emit(msg: dict) -> None:
    sys.stdout.write(json.dumps(msg) + "\n")
    sys.stdout.flush()


_ending = False  # the child is in its last clean-up (main's finally): a SIGTERM now must not cut it short


def _stop(*_: object) -> None:
    """SIGTERM (cancel, or the parent died): unwind through the writers, which delete their files."""
    if not _ending:
        raise SystemExit(1)


def _remove_leftovers(req: Any, finished: bool) -> None:
    """What a writer's own clean-up may not have reached: the signal can land inside it (a killed
    parent closes the child's stdout first, so a progress line's ``BrokenPipeError`` is unwinding
    through ``PC2Writer.abort`` when the kernel's SIGTERM arrives).  This process's PC2 temporary
    file (gone once committed) and, for a bake that did not finish, the maps' staging folder."""
    pc2_path = str(req["pc2_path"]) if "pc2_path" in req.files else ""
    if pc2_path:
        pc2.temporary_path(pc2_path).unlink(missing_ok=True)
    if not finished and "maps_staging" in req.files and str(req["maps_staging"]):
        shutil.rmtree(str(req["maps_staging"]), ignore_errors=True)


def main(argv: list[str]) -> int:
    """Child entry: ``in.npz out_dir``."""
    global _ending
    _ending = False
    signal.signal(signal.SIGTERM, _stop)
    die_with_parent()  # Blender killed: SIGTERM, which the writer's clean-up survives
    req = np.load(argv[0], allow_pickle=False)
    code = 1
    try:
        code = _bake(req, argv)
        return code
    finally:
        _ending = True  # first: a plain store, no point at which Python runs a signal handler
        _remove_leftovers(req, finished=code == 0)


def _bake(req: Any, argv: list[str]) -> int:
    """The child's work on its loaded input ``req``; 0 when every frame was written."""
    from ..solver.upsample import Upsampler
    from .fine_positions import bake_pc2, iter_fine_positions, tick

    out = Path(argv[1])
    try:
        request = BakeRequest.from_json(json.loads(str(req["request"])), where=argv[0])
        with user_errors(BakeError, f"cannot bake at {request.levels} levels: "):  # e.g. its memory budget
            up = Upsampler(req["V"], req["F"], request.levels)
        omega, z = req["omega"], req["z_re"] + 1j * req["z_im"]
        n = omega.shape[0]
        positions = req["positions"] if "positions" in req.files else None

        def progress(i: int, total: int) -> None:
            _emit({"type": "progress", "i": i, "n": total})

        if request.mode == "MAPS":
            _bake_maps(req, argv[0], up, omega, z, positions, out, progress)
            _emit({"type": "done"})
            return 0
        rest = getattr(up, "positions", None)
        if rest is None or np.shape(rest) != (int(up.n_vertices), 3):
            rest = up.frame(omega[0], z[0]).positions
        rest = np.asarray(rest, dtype=np.float32)
        np.savez(out / "mesh.npz", rest=rest, faces=np.asarray(up.faces))
        fine = iter_fine_positions(up, zip(omega, z, strict=True), scale=request.scale, positions=positions,
                                   offset_rest=rest if request.offset_only else None)
        if request.mode == "PC2":
            bake_pc2(fine, int(up.n_vertices), str(req["pc2_path"]), n_frames=n, start=float(req["start"]),
                     progress=progress)
        else:
            np.save(out / "frames.npy", np.stack(list(tick(fine, n, progress, None))).astype(np.float32))
    except Exception as exc:  # reported whole to the parent: the line it shows, a bug's traceback it logs
        import traceback

        user = is_user_error(exc)
        _emit({"type": "error", "message": str(exc) if user else f"{type(exc).__name__}: {exc}", "user": user,
               "traceback": "" if user else traceback.format_exc()})
        return 1
    _emit({"type": "done"})
    return 0


class BakeProcess:
    """One bake child.  ``done``/``total`` frames; :meth:`poll` -> 'running' | 'done' | 'error'."""

    def __init__(self, inputs: str | os.PathLike[str], tmp: str, pc2_path: str | os.PathLike[str] | None = None) -> None:
        self.tmp = tmp
        self.pc2_path = Path(pc2_path) if pc2_path else None
        self.t_start = time.perf_counter()
        self.done = 0
        self.total = 0
        self.error = ""
        self._state = "running"
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            [python_executable(), "-c", BOOT, str(ROOT), str(inputs), tmp],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
            env=child_env(),  # (solver.lifeline)
        )
        threading.Thread(target=self._read, daemon=True).start()

    @classmethod
    def start(
        cls, request: BakeRequest, timeline: Timeline, V: np.ndarray, F: np.ndarray, positions: np.ndarray | None,
        pc2_path: str | os.PathLike[str] | None, maps: MapsWork | None = None,
    ) -> BakeProcess:
        """Start the child on a planned bake (see :func:`write_request` for the arguments)."""
        tmp = stale_files.temporary_folder("cwf_bake_")
        path = os.path.join(tmp, "in.npz")
        try:
            write_request(path, request, timeline, V, F, positions, pc2_path, maps)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return cls(path, tmp, pc2_path)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if not line.startswith("{"):
                continue
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            with self._lock:
                if msg["type"] == "progress":
                    self.done, self.total = int(msg["i"]), int(msg["n"])
                elif msg["type"] == "done":
                    self._state = "done"
                elif msg["type"] == "error":
                    self.error, self._state = msg["message"], "error"
                    if msg.get("traceback"):
                        log.error("the bake process failed: %s\n%s", msg["message"], msg["traceback"].rstrip())
        err = (self.proc.stderr.read() if self.proc.stderr else "").strip()  # read to the end: the pipe never fills
        code = self.proc.wait()
        with self._lock:
            if self._state == "running":
                lines = err.splitlines()
                self.error = f"the bake process exited with code {code}" + (f": {lines[-1]}" if lines else "")
                self._state = "error"
                log.error("%s%s", self.error, f"; its last output:\n{chr(10).join(lines[-20:])}" if lines else "")

    def poll(self) -> str:
        with self._lock:
            return self._state

    def result(self) -> BakeFrames:
        """The finished bake's fine mesh and (shape keys) frames; the PC2 file is written (a MAPS
        bake: no mesh, the maps staged, the baker's report in ``info``)."""
        if self.poll() != "done":
            raise BakeError(self.error or "the bake is not done")
        report = os.path.join(self.tmp, "maps_report.json")
        if os.path.exists(report):
            with open(report, encoding="utf-8") as fh:
                info = json.load(fh)
            empty = np.zeros((0, 3), dtype=np.float32)
            n_fine = int(info.pop("n_fine"))
            return BakeFrames(empty, empty.astype(np.int64), n_fine, None, self.t_start, time.perf_counter(), info=info)
        with np.load(os.path.join(self.tmp, "mesh.npz")) as m:
            rest, faces = m["rest"], m["faces"]
        fpath = os.path.join(self.tmp, "frames.npy")
        frames = list(np.load(fpath)) if os.path.exists(fpath) else None
        return BakeFrames(rest, faces, int(rest.shape[0]), frames, self.t_start, time.perf_counter())

    def cancel(self) -> None:
        """Stop the child; no file of it is left (a child that had to be killed leaves its PC2
        writer's temporary file, removed here by the writer's naming rule)."""
        if self.proc.poll() is None:
            self.proc.terminate()  # SIGTERM: the child's writer deletes its temporary file
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.pc2_path is not None:
            pc2.temporary_path(self.pc2_path, self.proc.pid).unlink(missing_ok=True)

    def cleanup(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)
