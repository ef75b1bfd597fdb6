"""Solve entry point for a worker process or thread (no bpy).

``solve_segments(payload, progress, cancel)`` interpolates each consecutive keyframe pair with
``solver.interpolate.interpolate``.  Run as a process (see ``pipeline.solve_jobs``) it reads the
payload from an ``.npz`` file, writes the result to another one and reports on stdout, one
JSON object per line:

- ``{"type": "progress", "seg": s, "n_seg": n, "it": i, "energy": e, "gnorm": g, "fraction": f}``
- ``{"type": "provisional", "seg": s, "n_seg": n, "path": p, "stage": st, "index": i}`` when the
  payload asks for provisional results: ``p`` (``out_npz`` + ``.provisional<s>.npz``, one file
  per segment, replaced atomically each time) holds segment ``s``'s best guide frames so far,
  ``z (n_frames, nV)``, ``omega (n_frames, nE)``, ``times (n_frames,)`` (see
  ``interpolate(on_provisional=...)``); ``stage`` ``"pair"`` is a segment's final frames, sent
  when it is done and the next one starts (not for the last: ``done`` follows); the final result
  is the same with or without them
- ``{"type": "done", "path": out_npz}`` or ``{"type": "error", "message": text, "bad_input": b,
  "traceback": tb}``: ``message`` is ``"<Type>: <text>"``, ``bad_input`` True for the solver's
  ``ValueError`` (bad input: a user error), ``tb`` the whole traceback (the parent logs it)

The process ends when its parent does (``lifeline.die_with_parent``, the parent's pid in
``CWF_PARENT_PID``), so a killed Blender or command line leaves no solver running.

Payload arrays (solver edge order):

- ``V (nV, 3) float64``, ``F (nF, 3) int64``;
- ``omega (K, nE) float64``, ``amp (K, nV) float64``, ``z (K, nV) complex128``: the K >= 2
  keyframes in timeline order;
- ``face_flag (K-1, nF) int8`` and ``has_flag (K-1,) bool``: the edit's face flags for the
  pair ending at keyframe k+1 (``has_flag`` False: a global pair, no flags);
- ``n_frames () int``: guide frames per pair, both keyframes included;
- ``positions (K-1, n_frames, nV, 3) float64`` (optional): the base mesh's positions at every
  guide frame of every pair, for a deforming base mesh (``solver.deforming``);
- ``provisional () bool`` (optional, default False): report provisional results, at most one
  per ``provisional_interval () float`` seconds (optional, default
  ``solver.interpolate.PROVISIONAL_INTERVAL``) during the Newton iterations;
- ``task () str``: ``"interpolate"``; ``"selftest"`` only exercises the reporting protocol
  (fixed number of fake iterations, no solve) for the job runner's tests.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable

import numpy as np

ProgressFn = Callable[[int, int, int, float, float], None]  # seg, n_seg, it, energy, gnorm
ProvisionalFn = Callable[[int, int, object, dict], None]  # seg, n_seg, GuideFrames, info


def _cancelled_type() -> type[BaseException]:
    from .newton import SolveCancelled

    return SolveCancelled


def solve_segments(
    payload: dict,
    progress: ProgressFn | None = None,
    cancel: Callable[[], bool] | None = None,
    provisional: ProvisionalFn | None = None,
) -> dict:
    """Interpolate every consecutive keyframe pair.

    ``provisional(seg, n_seg, frames, info)`` receives segment ``seg``'s provisional guide frames
    while it is solved (``interpolate(on_provisional=...)``), and its final frames (``info["stage"]
    == "pair"``) when it is done and another segment follows; None: none are computed.

    Returns ``{"z": (K-1, n_frames, nV) complex128, "omega": (K-1, n_frames, nE) float64,
    "times": (K-1, n_frames) float64 in [0, 1], "iterations": (K-1,) int64, "energy": (K-1,)
    float64}``.  Raises ``solver.newton.SolveCancelled`` when ``cancel()`` becomes true.
    """
    task = str(payload.get("task", "interpolate"))
    K = int(np.asarray(payload["omega"]).shape[0]) if task != "selftest" else int(payload.get("K", 2))
    n_seg = K - 1
    n_frames = int(payload["n_frames"])
    cancel = cancel or (lambda: False)
    if task == "selftest":
        return _selftest(payload, n_seg, n_frames, progress, cancel)
    from .interpolate import SolveOptions, interpolate
    from .keyframe import Keyframe
    from .mesh import TriMesh

    mesh = TriMesh(payload["V"], payload["F"])
    options = SolveOptions(**({"provisional_interval": float(payload["provisional_interval"])}
                              if "provisional_interval" in payload else {}))
    zs, oms, ts, its, ens = [], [], [], [], []
    omega, amp, z = payload["omega"], payload["amp"], payload["z"]
    for s in range(n_seg):
        k0 = Keyframe(omega=omega[s].copy(), amp=amp[s].copy(), z=z[s].copy())
        k1 = Keyframe(omega=omega[s + 1].copy(), amp=amp[s + 1].copy(), z=z[s + 1].copy())
        flag = payload["face_flag"][s] if bool(payload["has_flag"][s]) else None

        def prog(it: int, energy: float, gnorm: float, _s: int = s) -> None:
            if progress is not None:
                progress(_s, n_seg, int(it), float(energy), float(gnorm))

        pos = payload["positions"][s] if "positions" in payload else None
        prov = None if provisional is None else (lambda fr, inf, _s=s: provisional(_s, n_seg, fr, inf))
        gf = interpolate(mesh, k0, k1, n_frames, face_flag=flag, progress=prog, cancel=cancel, positions=pos,
                         on_provisional=prov, options=options)
        if provisional is not None and s < n_seg - 1:  # the pairs done so far are final in a preview
            done = int((getattr(gf, "info", {}) or {}).get("provisional_results", 0)) + 1
            provisional(s, n_seg, gf, {"provisional": True, "stage": "pair", "index": done})
        ts.append(np.asarray(gf.times, dtype=np.float64))
        zs.append(np.asarray(gf.z))
        oms.append(np.asarray(gf.omega))
        info = getattr(gf, "info", {}) or {}
        its.append(int(info.get("iterations", -1)))
        ens.append(float(info.get("energy", np.nan)))
    return {
        "z": np.stack(zs),
        "omega": np.stack(oms),
        "times": np.stack(ts),
        "iterations": np.array(its, dtype=np.int64),
        "energy": np.array(ens, dtype=np.float64),
    }


def _selftest(payload: dict, n_seg: int, n_frames: int, progress: ProgressFn | None, cancel: Callable[[], bool]) -> dict:
    """Protocol exercise: ``iters`` fake iterations of ``delay`` seconds per segment."""
    iters = int(payload.get("iters", 5))
    delay = float(payload.get("delay", 0.01))
    nV = int(payload.get("nV", 4))
    nE = int(payload.get("nE", 5))
    for s in range(n_seg):
        for it in range(1, iters + 1):
            if cancel():
                raise _cancelled_type()("cancelled")
            time.sleep(delay)
            if progress is not None:
                progress(s, n_seg, it, 1.0 / it, 10.0 ** -it)
    return {
        "z": np.ones((n_seg, n_frames, nV), dtype=np.complex128),
        "omega": np.zeros((n_seg, n_frames, nE)),
        "times": np.tile(np.linspace(0.0, 1.0, n_frames), (n_seg, 1)),
        "iterations": np.full(n_seg, iters, dtype=np.int64),
        "energy": np.full(n_seg, 1.0 / iters),
    }


def load_payload(path: str) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def _provisional_writer(out_path: str) -> ProvisionalFn:
    """Write each provisional result to ``out_path + ".provisional<seg>.npz"`` (a temporary file
    renamed over it, so a reader never sees half a file; one file per segment, so a segment's
    final frames are not replaced by the next segment's first guess before the reader took them)
    and report it on stdout."""
    import os

    def write(seg: int, n_seg: int, frames, info: dict) -> None:
        path = f"{out_path}.provisional{seg}.npz"
        tmp = path + ".tmp"
        with open(tmp, "wb") as fh:
            np.savez(fh, z=frames.z, omega=frames.omega, times=frames.times)
        try:
            os.replace(tmp, path)
        except OSError:  # Windows: the reader has the old file open; skip this one (a newer one follows)
            os.remove(tmp)
            return
        _emit({"type": "provisional", "seg": seg, "n_seg": n_seg, "path": path, "stage": info["stage"],
               "index": int(info["index"])})

    return write


def main(argv: list[str]) -> int:
    """``worker in.npz out.npz``; returns the exit code."""
    from .lifeline import die_with_parent

    die_with_parent()
    in_path, out_path = argv[0], argv[1]
    try:
        payload = load_payload(in_path)

        def progress(seg: int, n_seg: int, it: int, energy: float, gnorm: float) -> None:
            _emit({"type": "progress", "seg": seg, "n_seg": n_seg, "it": it, "energy": energy, "gnorm": gnorm})

        provisional = _provisional_writer(out_path) if bool(payload.get("provisional", False)) else None
        result = solve_segments(payload, progress, provisional=provisional)
        np.savez(out_path, **result)
        _emit({"type": "done", "path": out_path})
        return 0
    except Exception as exc:  # reported whole to the parent, which shows the line and logs the traceback
        import traceback

        _emit({"type": "error", "message": f"{type(exc).__name__}: {exc}", "bad_input": isinstance(exc, ValueError),
               "traceback": traceback.format_exc()})
        return 1
