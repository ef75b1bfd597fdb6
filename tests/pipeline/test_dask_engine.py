"""A real Dask cluster on 127.0.0.1 (``dask scheduler`` + two ``dask worker`` processes): per-pair
solves and bake chunks through it equal one process bit for bit, and a worker killed mid-bake
costs only its task (issue 15).  The workers get the bpy-free code from the client
(``dask_engine.ship_code``): they run in an empty folder, without the repository on their path."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import cache_files_of, cache_of, read_state, solved_grid_blend

pytest.importorskip("distributed", reason="dask/distributed are development requirements (tools/requirements-dev.txt)")

REPO = Path(__file__).resolve().parents[2]


class Cluster:
    def __init__(self, folder: Path, workers: int = 2) -> None:
        self.folder = folder
        self.file = folder / "scheduler.json"
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": ""}
        dask = [sys.executable, "-m", "dask"]
        self.scheduler = subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(self.file)],
            cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        self._wait(lambda: self.file.is_file() and self.file.stat().st_size > 0, "the scheduler")
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = [
            subprocess.Popen(
                [*dask, "worker", self.address, "--nworkers", "1", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--host", "127.0.0.1", "--local-directory", str(folder / f"w{i}")],
                cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )
            for i in range(workers)
        ]
        if workers:
            from distributed import Client

            with Client(self.address, timeout=30) as c:
                c.wait_for_workers(workers, timeout=60)

    def _wait(self, ok, what: str, timeout: float = 60) -> None:
        t = time.monotonic() + timeout
        while not ok():
            if time.monotonic() > t or self.scheduler.poll() is not None:
                self.stop()
                pytest.fail(f"{what} did not start")
            time.sleep(0.1)

    def stop(self) -> None:
        for p in [*getattr(self, "workers", []), self.scheduler]:
            if p.poll() is None:
                p.terminate()
        for p in [*getattr(self, "workers", []), self.scheduler]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield c
    finally:
        c.stop()
    assert all(p.poll() is not None for p in [*c.workers, c.scheduler])


@pytest.fixture(scope="module")
def solved(tmp_path_factory) -> Path:
    return solved_grid_blend(tmp_path_factory.mktemp("dask_shot"), n=12, last=40, keys=(20,), guide=5, uv=True)


@pytest.fixture
def scene(registered_extension, solved, tmp_path):
    import bpy

    blend = tmp_path / "shot.blend"
    blend.write_bytes(solved.read_bytes())
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    from complex_wrinkle_fields.cwf_addon import api, bake_scene, farm, state

    return bpy, bpy.data.objects["Cloth"], api, bake_scene, farm, state


def _one_process_pc2(bpy, bake_scene, obj, out: Path, levels: int) -> bytes:
    res = bake_scene.bake(obj, bake_scene.BakeRequest(mode="PC2", levels=levels, frames=(1, 40), out=str(out)))
    data = Path(bpy.path.abspath(res.files[0])).read_bytes()
    bake_scene.remove_bake(obj)
    return data


def test_two_pair_solve_and_bake_on_dask_equal_one_process(cluster, scene, tmp_path):
    bpy, obj, api, bake_scene, farm, state = scene
    ref = state.read_solution(obj)
    done = []
    sol = api.solve_on_cluster(obj, cluster.address, n_frames=5, progress=lambda i, n: done.append((i, n)))
    assert done == [(1, 2), (2, 2)] and sol.n_segments == 2
    got = state.read_solution(obj)
    np.testing.assert_array_equal(got.z, ref.z)
    np.testing.assert_array_equal(got.omega, ref.omega)
    assert state.solution_is_current(obj)

    want = _one_process_pc2(bpy, bake_scene, obj, tmp_path / "one", 3)
    seen = []
    from complex_wrinkle_fields.pipeline.dask_engine import TaskStats

    stats = TaskStats()
    request = bake_scene.BakeRequest(levels=3, frames=(1, 40), out=str(tmp_path / "dask"), chunk_frames=7)
    res = farm.bake_on_cluster(obj, cluster.address, request, progress=lambda i, n: seen.append(i), stats=stats)
    assert Path(bpy.path.abspath(res.files[0])).read_bytes() == want
    assert seen == sorted(seen) and seen[-1] == 40 and len(seen) == 6  # 6 chunks of <= 7 frames, as they finished
    assert stats.tasks == 6 and stats.received_bytes < 10_000  # frames go to the shared cache, not the client
    mod = res.object.modifiers["CWF Cache"]
    assert mod.type == "MESH_CACHE" and obj.cwf_bake.result == res.object
    assert sorted(p.name for p in (tmp_path / "dask").iterdir()) == cache_files_of(cache_of(tmp_path / "dask"))
    from distributed import Client

    with Client(cluster.address, timeout=30) as c:  # the workers ran the shipped bpy-free code only
        mods = c.run(lambda: sorted({m.split(".")[0] for m in __import__("sys").modules if "cwf" in m or m == "bpy"}))
    assert len(mods) == 2 and all("bpy" not in v and any(m.startswith("cwf_farm_") for m in v) for v in mods.values()), mods
    assert not any(m.startswith("complex_wrinkle") for v in mods.values() for m in v)


def test_a_cluster_bake_installs_what_a_one_process_bake_installs(cluster, solved, tmp_path, registered_extension):
    """One install path: ``bake_on_cluster`` ends in ``bake_scene.install_bake`` as a one-process
    bake does (object, record, Mesh Cache, cache bytes; the preview removed; the source's Mirror
    kept on the result above the cache)."""
    import bpy
    from _bake_helpers import installed_bake, open_with_preview
    from complex_wrinkle_fields.cwf_addon import api

    def mirrored(folder):
        obj = open_with_preview(bpy, solved, folder)
        obj.modifiers.new("Mirror", "MIRROR")
        return obj

    settings = dict(levels=1, frames=(3, 37), out="//cache", scale=0.8)
    api.bake(mirrored(tmp_path / "local"), **settings)
    local = installed_bake(bpy, "Cloth")
    assert local["preview"] is None and local["preview_objects"] == []
    assert local["modifiers"][1:] == [("Mirror", "MIRROR", True, True)]
    res = api.bake(mirrored(tmp_path / "dask"), scheduler=cluster.address, chunk_frames=8, **settings)
    assert installed_bake(bpy, "Cloth") == local and res.info["chunked"]
    cache = cache_of(tmp_path / "dask" / "cache")
    assert sorted(p.name for p in cache.parent.iterdir()) == cache_files_of(cache)


def test_a_cluster_bake_refuses_local_workers_and_shape_keys(scene, tmp_path):
    bpy, obj, api, bake_scene, farm, state = scene
    from complex_wrinkle_fields.pipeline.errors import BakeSettingError

    with pytest.raises(BakeSettingError, match=r"Workers \(workers\) must be 1 for a bake on a Dask cluster .*got 2"):
        api.bake(obj, levels=1, workers=2, out=str(tmp_path / "c"), scheduler="tcp://127.0.0.1:1")  # before connecting
    with pytest.raises(BakeSettingError, match=r"a bake on a Dask cluster writes PC2 or MAPS only, got mode 'SHAPE_KEYS'"):
        api.bake(obj, mode="SHAPE_KEYS", levels=1, scheduler="tcp://127.0.0.1:1")
    assert obj.cwf_bake.result is None and not (tmp_path / "c").exists()


def test_a_maps_bake_on_dask_equals_one_process(cluster, scene, tmp_path):
    """Chunks of frames as Dask tasks (each worker builds its map baker once and stages its frames in
    the job's shared staging folder): the sequence and sidecar are the one-process bake's bytes."""
    bpy, obj, api, bake_scene, farm, state = scene
    settings = dict(mode="MAPS", levels=2, frames=(1, 40), resolution=256, normal_depth=16)
    api.bake(obj, out=str(tmp_path / "one"), **settings)
    want = {p.name: p.read_bytes() for p in (tmp_path / "one").iterdir() if not p.name.startswith(".")}
    assert len(want) == 81
    seen = []
    res = api.bake(obj, out=str(tmp_path / "dask"), scheduler=cluster.address, chunk_frames=9,
                   progress=lambda i, n: seen.append(i), **settings)
    got = {p.name: p.read_bytes() for p in (tmp_path / "dask").iterdir() if not p.name.startswith(".")}
    assert got == want and res.info["chunked"] and res.object == obj and obj.cwf_bake.baked_mode == "MAPS"
    assert seen == sorted(seen) and seen[-1] == 40 and len(seen) == 5  # 5 chunks of <= 9 frames
    assert sorted(p.name for p in (tmp_path / "dask").iterdir() if p.name.startswith(".")) == [".Cloth_maps.json.owner"]


def test_cli_scheduler_solves_and_bakes(cluster, solved, tmp_path):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(solved.read_bytes())
    ref = tmp_path / "ref"
    r = subprocess.run([sys.executable, str(REPO / "cwf_cli.py"), "--blend", str(blend), "--object", "Cloth",
                        "--levels", "2", "--frames", "1-40", "--out", str(ref), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, str(REPO / "cwf_cli.py"), "--blend", str(blend), "--object", "Cloth", "--solve",
                        "--guide-frames", "5", "--scheduler", cluster.address, "--levels", "2", "--frames", "1-40",
                        "--out", str(tmp_path / "dask"), "--chunk-frames", "15", "--save"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "solved keyframe pair 2/2" in r.stdout and "baked frame 40/40" in r.stdout
    assert cache_of(tmp_path / "dask").read_bytes() == cache_of(ref).read_bytes()
    st = read_state(blend, tmp_path / "st.npz")
    assert bool(st["current"]) and st["mods"][0][0] == "MESH_CACHE"
    r = subprocess.run([sys.executable, str(REPO / "cwf_cli.py"), "--blend", str(blend), "--object", "Cloth",
                        "--scheduler", "localhost:1", "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert r.returncode == 1 and "is not a Dask scheduler address: use tcp://HOST:PORT" in r.stderr, r.stderr


def test_failing_chunk_fails_the_bake_clearly_with_nothing_attached(cluster, scene, tmp_path):
    bpy, obj, api, bake_scene, farm, state = scene
    out = tmp_path / "dask"
    ids = {c: sorted(x.name for x in getattr(bpy.data, c)) for c in ("objects", "meshes")}

    def progress(i: int, n: int) -> None:
        for src in out.glob("Cloth-*.cwfbake/source.npz"):  # another process re-prepares the job meanwhile
            src.write_bytes(src.read_bytes() + b"\0")

    with pytest.raises(api.BakeError, match=r"bake chunk \d+ of 20 failed on a worker: .*changed since the bake was prepared"):
        api.bake(obj, levels=3, frames=(1, 40), out=str(out), scheduler=cluster.address, chunk_frames=2,
                 progress=progress)
    assert sorted(p.name for p in out.iterdir()) == []  # no cache, no staging file, no job
    assert {c: sorted(x.name for x in getattr(bpy.data, c)) for c in ("objects", "meshes")} == ids
    assert obj.cwf_bake.result is None


def test_a_bug_in_a_task_arrives_with_its_traceback(cluster, extension, caplog):
    from complex_wrinkle_fields.pipeline import dask_engine
    from distributed import Client

    with Client(cluster.address, timeout=30) as client, caplog.at_level("ERROR", logger=dask_engine.__name__):
        with pytest.raises(RuntimeError, match=r"^chunk 1 of 1 failed on a worker with TypeError") as bug:
            dask_engine.run_tasks(client, "pipeline.chunks", "split_frames", [("one", 10, 2)], what="chunk")
    notes = "\n".join(bug.value.__notes__)
    assert "raised on the Dask worker:" in notes and "in split_frames" in notes and "Traceback" in notes
    logged = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(logged) == 1 and "in split_frames" in logged[0]


def test_a_cluster_without_a_worker_ends_with_a_clear_error(solved, tmp_path):
    """No worker ever joins: the solve waits Worker Wait seconds, saying so, then exits 1 with one
    line; nothing is written."""
    sched = Cluster(tmp_path, workers=0)
    try:
        blend = tmp_path / "shot.blend"
        blend.write_bytes(solved.read_bytes())
        t = time.monotonic()
        r = subprocess.run([sys.executable, str(REPO / "cwf_cli.py"), "--blend", str(blend), "--object", "Cloth",
                            "--solve", "--guide-frames", "5", "--scheduler", sched.address, "--worker-wait", "4",
                            "--out", str(tmp_path / "out"), "--save"], capture_output=True, text=True, timeout=300)
        took = time.monotonic() - t
    finally:
        sched.stop()
    assert r.returncode == 1, r.stderr[-2000:]
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"cwf: error: no Dask worker is connected to {sched.address} (waited 4 s, "
                                                "Worker Wait is 4 s)"), r.stderr
    assert "cwf: waiting for a Dask worker at" in r.stdout and took < 120
    assert blend.read_bytes() == solved.read_bytes() and not (tmp_path / "out").exists()


def test_a_cluster_whose_only_worker_died_ends_with_a_clear_error(registered_extension, solved, tmp_path):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api

    sched = Cluster(tmp_path, workers=1)
    blend = tmp_path / "shot.blend"
    blend.write_bytes(solved.read_bytes())
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.data.objects["Cloth"]
    out = tmp_path / "out"

    def progress(i: int, n: int) -> None:  # the first chunk is in: the only worker dies for good
        if sched.workers[0].poll() is None:
            os.kill(sched.workers[0].pid, signal.SIGKILL)

    try:
        with pytest.raises(api.BakeError, match=r"no Dask worker is connected to .* \(waited 3 s, Worker Wait is 3 s\): "
                                                r"the bake chunks were not run"):
            api.bake(obj, levels=2, frames=(1, 40), out=str(out), scheduler=sched.address, chunk_frames=4,
                     worker_wait=3, progress=progress)
    finally:
        sched.stop()
    assert obj.cwf_bake.result is None and sorted(p.name for p in out.iterdir()) == []


@pytest.mark.parametrize("address", ["tcp://host:notaport", "tcp://127.0.0.1:99999", "localhost:8786", "tcp://"])
def test_a_bad_scheduler_address_is_one_line(solved, tmp_path, address):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(solved.read_bytes())
    r = subprocess.run([sys.executable, str(REPO / "cwf_cli.py"), "--blend", str(blend), "--object", "Cloth", "--solve",
                        "--scheduler", address, "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and r.stderr.strip() == (
        f"cwf: error: scheduler {address!r} is not a Dask scheduler address: use tcp://HOST:PORT (PORT a number in "
        "1..65535, e.g. tcp://10.0.0.5:8786)"), r.stderr
    assert blend.read_bytes() == solved.read_bytes()


def test_worker_killed_mid_bake_costs_only_its_task(cluster, scene, tmp_path):
    """Runs last: it leaves the cluster with one worker."""
    bpy, obj, api, bake_scene, farm, state = scene
    want = _one_process_pc2(bpy, bake_scene, obj, tmp_path / "one", 3)
    from distributed import Client

    victim = cluster.workers[0]
    seen, lost = [], []
    watcher = Client(cluster.address, timeout=30)

    def progress(i: int, n: int) -> None:
        if not seen:  # a machine lost with chunks assigned to it (running or queued there)
            lost.extend(watcher.processing().get(address, ()))
            os.kill(victim.pid, signal.SIGKILL)
        seen.append(i)

    try:
        address = next(a for a, pid in watcher.run(os.getpid).items() if pid == victim.pid)
        res = api.bake(obj, levels=3, frames=(1, 40), out=str(tmp_path / "dask"), scheduler=cluster.address,
                       chunk_frames=2, progress=progress)
    finally:
        watcher.close()
    assert victim.wait(timeout=10) == -signal.SIGKILL
    assert lost, "the killed worker held no task: the test did not test a lost task"
    assert seen[-1] == 40 and len(seen) == 20
    assert Path(bpy.path.abspath(res.files[0])).read_bytes() == want
    assert sorted(p.name for p in (tmp_path / "dask").iterdir()) == cache_files_of(cache_of(tmp_path / "dask"))
