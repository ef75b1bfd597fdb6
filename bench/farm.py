#!/usr/bin/env python3
"""Farm benchmark: one chunked bake run four ways, timed, with every process's peak memory.

Prints one JSON object.  The bake (default 200 frames x ~512K fine vertices, 3 levels on a grid,
the synthetic turning plane wave of ``bench/bake.py``) is prepared once (``pipeline.chunks``) and
then baked by:

- ``one_process``: one ``cwf_cli.py bake-chunk --frames 1-200`` process (the reference bytes);
- ``chunks_2``: two ``bake-chunk`` processes at once (1-100 and 101-200), as a farm runs them;
- ``dask_1`` / ``dask_2``: a ``dask scheduler`` and 1 or 2 ``dask worker --nthreads 1`` processes
  on 127.0.0.1, the bake submitted in chunks of ``--chunk-frames`` (``pipeline.dask_engine``).

Per run: wall seconds (and their ratio to the yardstick), each process's CPU seconds (less
sensitive than wall time to other jobs on a shared machine), its peak RSS (``wait4``
rusage of the finished process: chunk processes, workers, scheduler; ``ru_maxrss`` of this
process for the client), and the bytes moved per frame: the cache bytes written to the shared
folder, the job input read (``source.npz``, once per task or process), and for Dask the pickled
task arguments and results between client and workers.  Every run's cache is checked equal to
the one-process bytes.  Nothing here needs Blender: the bake core and the chunk commands are
bpy-free.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/farm.py
    .venv/bin/python bench/farm.py --frames 40 --fine 100000        # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]
YARDSTICK = REPO.parent / "shared" / "tools" / "yardstick.py"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": ""}


def _bare_pipeline() -> types.ModuleType:
    """The repository as a bare package (its ``__init__`` registers Blender classes: not run)."""
    pkg = types.ModuleType("cwf_bench")
    pkg.__path__ = [str(REPO)]
    sys.modules["cwf_bench"] = pkg
    import importlib

    return importlib.import_module("cwf_bench.pipeline.chunks")


CPU: dict[int, float] = {}  # pid -> user + system CPU seconds of a finished child


def _wait(p: subprocess.Popen) -> tuple[int, float]:
    """Exit code and peak RSS (MB) of a finished child, from ``wait4`` (its CPU time into CPU)."""
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    CPU[p.pid] = ru.ru_utime + ru.ru_stime
    return p.returncode, round(ru.ru_maxrss / 1024, 1)


def _chunk_procs(job: Path, ranges: list[tuple[int, int]]) -> dict:
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, str(REPO / "cwf_cli.py"), "bake-chunk", "--job", str(job), "--frames",
                               f"{a}-{b}", "--quiet"], env=ENV) for a, b in ranges]
    peaks = []
    for p in procs:
        rc, peak = _wait(p)
        if rc != 0:
            raise SystemExit(f"bake-chunk failed with {rc}")
        peaks.append(peak)
    return {"seconds": round(time.perf_counter() - t0, 2), "processes": len(procs), "peak_rss_mb": {"chunk": peaks},
            "cpu_seconds": [round(CPU[p.pid], 1) for p in procs]}


def _noop(i: int) -> int:
    return i


def _dask_run(chunks, job, n_workers: int, chunk_frames: int, folder: Path) -> dict:
    from cwf_bench.pipeline import dask_engine
    from distributed import Client

    sched_file = folder / f"scheduler{n_workers}.json"
    dask = [sys.executable, "-m", "dask"]
    sched = subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                              "--scheduler-file", str(sched_file)], env=ENV, cwd=folder,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not (sched_file.is_file() and sched_file.stat().st_size):
        time.sleep(0.1)
    address = json.loads(sched_file.read_text())["address"]
    workers = [subprocess.Popen([*dask, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                 "--host", "127.0.0.1", "--local-directory", str(folder / f"w{n_workers}_{i}")],
                                env=ENV, cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
               for i in range(n_workers)]
    client = Client(address, timeout=60)
    client.wait_for_workers(n_workers, timeout=120)
    ranges = chunks.split_frames(job.frame_start, job.frame_end, chunk_frames)
    stats = dask_engine.TaskStats()
    t0 = time.perf_counter()
    dask_engine.run_tasks(client, "pipeline.chunks", "bake_chunk", [(str(job.path), a, b) for a, b in ranges],
                          what="bake chunk", stats=stats)
    seconds = time.perf_counter() - t0
    t1 = time.perf_counter()  # the scheduler's cost of one task: 500 empty tasks, round trip
    client.gather(client.map(_noop, range(500), pure=False))
    per_task = (time.perf_counter() - t1) / 500
    client.close()
    for p in workers:
        p.terminate()
    wpeaks = [_wait(p)[1] for p in workers]
    sched.terminate()
    speak = _wait(sched)[1]
    return {"seconds": round(seconds, 2), "workers": n_workers, "tasks": stats.tasks, "chunk_frames": chunk_frames,
            "peak_rss_mb": {"worker": wpeaks, "scheduler": speak}, "empty_task_ms": round(1000 * per_task, 2),
            "cpu_seconds": {"worker": [round(CPU[p.pid], 1) for p in workers], "scheduler": round(CPU[sched.pid], 1)},
            "dask_sent_bytes": stats.sent_bytes, "dask_received_bytes": stats.received_bytes}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--fine", type=int, default=512_000, help="target fine vertex count")
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--chunk-frames", type=int, default=10, help="frames per Dask task")
    ap.add_argument("--runs", default="one_process,chunks_2,dask_1,dask_2")
    args = ap.parse_args()
    import numpy as np
    from _bake_helpers import grid, plane_wave_segments

    chunks = _bare_pipeline()
    from cwf_bench.pipeline import bake_request, timeline

    yard = None
    if YARDSTICK.is_file():
        out = subprocess.run([sys.executable, str(YARDSTICK)], capture_output=True, text=True, env=ENV)
        yard = float(out.stdout.split()[-1])
    side = int(round((np.sqrt(args.fine) - 1) / 2 ** args.levels)) + 1
    V, F = grid(side)
    segs = plane_wave_segments(V, F, [1, args.frames], amp=0.01, wavelength=0.2, n_per_segment=9)
    src = timeline.SolvedSource(V, F, [timeline.Segment(a, b, timeline.guide_frames(z, om)) for a, b, z, om in segs])
    n_fine = chunks.fine_vertex_count(V, F, args.levels)
    report: dict = {"frames": args.frames, "levels": args.levels, "coarse_vertices": int(V.shape[0]),
                    "fine_vertices": n_fine, "frame_bytes": n_fine * 12, "yardstick_s": yard,
                    "load_average_before": [round(x, 2) for x in os.getloadavg()], "runs": {}}
    with tempfile.TemporaryDirectory(prefix="cwf_farm_bench_") as tmp:
        folder = Path(tmp)
        request = bake_request.BakeRequest(levels=args.levels, frames=(1, args.frames), out=str(folder))
        job = chunks.prepare_bake(folder / "Bench.cwfbake", src, request, target=folder / "Bench.pc2", n_verts=n_fine)
        source_bytes = (job.path / "source.npz").stat().st_size
        report["source_npz_bytes"] = source_bytes
        half = args.frames // 2
        ref = None
        for run in args.runs.split(","):
            chunks.discard_chunks(job.path)
            if run == "one_process":
                r = _chunk_procs(job.path, [(1, args.frames)])
                reads = 1
            elif run == "chunks_2":
                r = _chunk_procs(job.path, [(1, half), (half + 1, args.frames)])
                reads = 2
            elif run.startswith("dask_"):
                r = _dask_run(chunks, job, int(run.split("_")[1]), args.chunk_frames, folder)
                reads = r["tasks"]
                r["dask_bytes_per_frame"] = round((r["dask_sent_bytes"] + r["dask_received_bytes"]) / args.frames, 1)
            else:
                raise SystemExit(f"unknown run {run!r}")
            missing, damaged = chunks.check_bake(job)
            digest = chunks.file_digest(job.staging)
            ref = ref or digest
            r.update(complete=not missing and not damaged, same_bytes_as_first_run=digest == ref,
                     cache_bytes_written_per_frame=n_fine * 12,
                     job_input_bytes_read_per_frame=round(reads * source_bytes / args.frames, 1))
            if yard:
                r["seconds_per_yardstick"] = round(r["seconds"] / yard, 1)
            report["runs"][run] = r
            print(json.dumps({run: r}), file=sys.stderr, flush=True)
    report["client_peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    report["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
