"""A bake's fine frames in a worker process: what the UI's background bake runs.

A thread in Blender's process shares the interpreter lock with the UI: every panel is drawn by
Python, and the upsampler's long library calls (libigl, scipy) hold the lock, so the UI stalled
for seconds (measured in the real UI: timer gaps up to 7.8 s with a bake thread).  In a separate
process nothing is shared.  The parent writes the request (coarse frames, mesh, options) to an
``.npz``, the child (``python -c BOOT ext_root in.npz out_dir``) upsamples and displaces every
frame (``fine_positions.iter_fine_positions``) and writes the PC2 file (atomically,
``pc2.PC2Writer``) or the shape-key frames, printing one JSON line per frame.  SIGTERM (cancel)
aborts the writer, so no partial or temporary file is left.  No bpy, here or in the child.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from .errors import BakeError

ROOT = Path(__file__).resolve().parent.parent  # the extension folder (pipeline/ and solver/ inside)

# The child loads the extension folder as a bare package (its __init__, which needs bpy, is not
# run), so pipeline's relative imports of solver work.
BOOT = (
    "import sys, types\n"
    "p = types.ModuleType('cwf_pkg'); p.__path__ = [sys.argv[1]]; sys.modules['cwf_pkg'] = p\n"
    "import cwf_pkg.pipeline.bake_process as w\n"
    "sys.exit(w.main(sys.argv[2:]))\n"
)


def write_request(
    path: str | os.PathLike[str], *, V: np.ndarray, F: np.ndarray, levels: int, omega: np.ndarray, z: np.ndarray,
    scale: float, offset_only: bool, positions: np.ndarray | None, mode: str, pc2_path: str, start: float,
) -> None:
    """The request file: ``omega (n, nE)``, ``z (n, nV)`` coarse frames; ``positions (n, nV, 3)``
    of a deforming base or None; ``mode`` 'PC2' (write ``pc2_path``) or 'SHAPE_KEYS'."""
    z = np.asarray(z, dtype=np.complex128)
    extra = {} if positions is None else {"positions": np.asarray(positions, dtype=np.float64)}
    np.savez(path, V=V, F=F, levels=np.array(int(levels)), omega=omega, z_re=z.real, z_im=z.imag,
             scale=np.array(float(scale)), offset_only=np.array(bool(offset_only)), mode=np.array(mode),
             pc2_path=np.array(str(pc2_path)), start=np.array(float(start)), **extra)


def _emit(msg: dict) -> None:
    sys.stdout.write(json.dumps(msg) + "\n")
    sys.stdout.flush()


def main(argv: list[str]) -> int:
    """Child entry: ``in.npz out_dir``."""
    from ..solver.upsample import Upsampler
    from .fine_positions import bake_pc2, iter_fine_positions, tick

    def stop(*_: object) -> None:
        raise SystemExit(1)  # unwinds through the PC2 writer, which deletes its temporary file

    signal.signal(signal.SIGTERM, stop)
    req = np.load(argv[0], allow_pickle=False)
    out = Path(argv[1])
    try:
        up = Upsampler(req["V"], req["F"], int(req["levels"]))
        omega, z = req["omega"], req["z_re"] + 1j * req["z_im"]
        n = omega.shape[0]
        positions = req["positions"] if "positions" in req.files else None
        rest = getattr(up, "positions", None)
        if rest is None or np.shape(rest) != (int(up.n_vertices), 3):
            rest = up.frame(omega[0], z[0]).positions
        rest = np.asarray(rest, dtype=np.float32)
        np.savez(out / "mesh.npz", rest=rest, faces=np.asarray(up.faces))
        fine = iter_fine_positions(up, zip(omega, z, strict=True), scale=float(req["scale"]), positions=positions,
                                   offset_rest=rest if bool(req["offset_only"]) else None)

        def progress(i: int, total: int) -> None:
            _emit({"type": "progress", "i": i, "n": total})

        if str(req["mode"]) == "PC2":
            bake_pc2(fine, int(up.n_vertices), str(req["pc2_path"]), n_frames=n, start=float(req["start"]),
                     progress=progress)
        else:
            np.save(out / "frames.npy", np.stack(list(tick(fine, n, progress, None))).astype(np.float32))
    except Exception as exc:  # reported to the parent, which shows it
        _emit({"type": "error", "message": f"{type(exc).__name__}: {exc}"})
        return 1
    _emit({"type": "done"})
    return 0


class BakeProcess:
    """One bake child.  ``done``/``total`` frames; :meth:`poll` -> 'running' | 'done' | 'error'."""

    def __init__(self, request: str | os.PathLike[str], tmp: str) -> None:
        from .solve_jobs import _child_env, python_executable

        self.tmp = tmp
        self.done = 0
        self.total = 0
        self.error = ""
        self._state = "running"
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            [python_executable(), "-c", BOOT, str(ROOT), str(request), tmp],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=_child_env(),
        )
        threading.Thread(target=self._read, daemon=True).start()

    @classmethod
    def start(cls, **request) -> BakeProcess:
        tmp = tempfile.mkdtemp(prefix="cwf_bake_")
        path = os.path.join(tmp, "in.npz")
        write_request(path, **request)
        return cls(path, tmp)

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
        code = self.proc.wait()
        with self._lock:
            if self._state == "running":
                err = (self.proc.stderr.read() if self.proc.stderr else "").strip().splitlines()
                self.error = f"the bake process exited with code {code}" + (f": {err[-1]}" if err else "")
                self._state = "error"

    def poll(self) -> str:
        with self._lock:
            return self._state

    def result(self) -> tuple[np.ndarray, np.ndarray, list[np.ndarray] | None]:
        """``(rest (nV', 3) float32, faces (nF', 3), shape-key frames or None)``."""
        if self.poll() != "done":
            raise BakeError(self.error or "the bake is not done")
        with np.load(os.path.join(self.tmp, "mesh.npz")) as m:
            rest, faces = m["rest"], m["faces"]
        fpath = os.path.join(self.tmp, "frames.npy")
        frames = list(np.load(fpath)) if os.path.exists(fpath) else None
        return rest, faces, frames

    def cancel(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()  # SIGTERM: the child's writer deletes its temporary file
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def cleanup(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)
