"""Bakes with upsampling worker processes give the same bits as one process (static base)."""

from __future__ import annotations

import numpy as np
import pytest
from _bake_helpers import bake_modules, grid, plane_wave_segments

KEY_FRAMES = (1, 5, 9)


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.pipeline import bake_pool, pc2
    from complex_wrinkle_fields.solver.upsample import Upsampler

    return factory_scene, bake_modules(), bake_pool, pc2, Upsampler


def _source(m, n=7):
    V, F = grid(n)
    segs = [m.timeline.Segment(a, b, m.timeline.guide_frames(z, om)) for a, b, z, om in plane_wave_segments(V, F, KEY_FRAMES, amp=0.03)]
    return m.timeline.SolvedSource(V, F, segs)


@pytest.mark.parametrize("scale", [1.0, 2.5])
def test_pool_matches_one_process(env, scale):
    _, m, bake_pool, _, Upsampler = env
    src = _source(m)
    up = Upsampler(src.V, src.F, 2)
    assert bake_pool.supports(up)
    tl = m.timeline.Timeline(list(src.segments), KEY_FRAMES[0], KEY_FRAMES[-1])
    one = np.asarray(list(m.fine_positions.iter_fine_positions(up, tl, scale=scale, workers=1)))
    two = np.asarray(list(m.fine_positions.iter_fine_positions(up, tl, scale=scale, workers=2)))
    assert one.shape == (9, up.n_vertices, 3) and one.dtype == np.float32
    np.testing.assert_array_equal(two, one)
    # and both are the upsampler's wrinkled surface, rounded to float32
    om, z = tl.coarse_frame(5)
    ref = up.frame(om, z).displaced(scale)
    np.testing.assert_allclose(one[4], ref, rtol=0, atol=1e-6)
    assert np.abs(ref - up.positions).max() > 0.02 * scale  # the wrinkles are really there


def test_pc2_bake_with_workers_is_identical(env, tmp_path):
    bpy, m, _, pc2, Upsampler = env
    src = _source(m)
    data = []
    for workers in (1, 2):
        name = f"Cloth{workers}"
        obj = bpy.data.objects.new(name, m.bake_writers.new_mesh(name, src.V, src.F))
        bpy.context.scene.collection.objects.link(obj)
        up = Upsampler(src.V, src.F, 2)
        res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=2, out=str(tmp_path / name), workers=workers), source=src, upsampler=up)
        header, frames = pc2.read_pc2(res.files[0], mmap=False)
        assert header.n_frames == 9 and header.n_verts == up.n_vertices
        data.append(frames)
    np.testing.assert_array_equal(data[1], data[0])


def test_stand_in_without_static_mesh_is_not_pooled(env):
    _, _, bake_pool, _, _ = env

    class NoMesh:
        n_vertices = 4

        def upsample_z(self, omega, z):
            return z

    assert not bake_pool.supports(NoMesh())


def test_deforming_base_pool_matches_one_process(env):
    _, m, _, _, Upsampler = env
    src = _source(m)
    up = Upsampler(src.V, src.F, 2)
    tl = m.timeline.Timeline(list(src.segments), KEY_FRAMES[0], KEY_FRAMES[-1])
    t = np.arange(tl.n_frames)[:, None]
    positions = [src.V + np.c_[0.0 * src.V[:, :2], 0.1 * np.sin(src.V[:, 0] + 0.3 * k)] for k in t[:, 0]]
    one = np.asarray(list(m.fine_positions.iter_fine_positions(up, tl, positions=positions, workers=1)))
    two = np.asarray(list(m.fine_positions.iter_fine_positions(up, tl, positions=positions, workers=2)))
    np.testing.assert_array_equal(two, one)
    assert np.ptp(one[:, :, 2]) > 0.1  # the base really moves


class _DiesOnFrame:
    """An upsampler whose worker process is killed (as by the OOM killer) on one frame."""

    def __init__(self, up, die_at: float) -> None:
        self.up, self.die_at = up, die_at
        self.faces, self.n_vertices = up.faces, up.n_vertices

    def frame(self, omega, z, V=None):
        import os
        import signal

        if V is not None and float(V[0, 2]) == self.die_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return self.up.frame(omega, z, V)


def test_dead_worker_raises_instead_of_hanging(env):
    _, m, bake_pool, _, Upsampler = env
    src = _source(m)
    tl = m.timeline.Timeline(list(src.segments), KEY_FRAMES[0], KEY_FRAMES[-1])
    positions = [src.V + [0.0, 0.0, 0.01 * k] for k in range(tl.n_frames)]
    up = _DiesOnFrame(Upsampler(src.V, src.F, 1), die_at=float(positions[5][0, 2]))
    with pytest.raises(bake_pool.WorkerLostError, match=r"a bake worker process died \(pid \d+ \(killed by SIGKILL\)"):
        list(m.fine_positions.iter_fine_positions(up, tl, positions=positions, workers=2))


class _Resetting:
    """A worker pipe that fails as one to a SIGKILLed worker can: reset on recv or broken on send."""

    def __init__(self, conn, on: str) -> None:
        self.conn, self.on = conn, on

    def fileno(self) -> int:
        return self.conn.fileno()

    def poll(self, *a) -> bool:
        return self.conn.poll(*a)

    def send(self, obj) -> None:
        if self.on == "send":
            raise BrokenPipeError(32, "Broken pipe")
        self.conn.send(obj)

    def recv(self):
        self.conn.recv()
        raise ConnectionResetError(104, "Connection reset by peer")

    def close(self) -> None:
        self.conn.close()


@pytest.mark.parametrize("on", ["recv", "send"])
def test_a_reset_or_broken_worker_pipe_is_a_lost_worker(env, on):
    """ECONNRESET / EPIPE from a killed worker's pipe are reported as the worker's death, not as
    an OS error (seen once in the kill -9 reliability test: "[Errno 104] Connection reset by peer")."""
    bake_pool = env[2]
    pool = bake_pool._Pool(1, None, 1.0, abs)
    try:
        pool.conns[0] = _Resetting(pool.conns[0], on)
        with pytest.raises(bake_pool.WorkerLostError, match="a bake worker process died"):
            list(pool.ordered(iter([-1.0, -2.0])))
    finally:
        pool.stop()


def _divide(x):
    return 1 / x  # x = 0: a bug in a worker's task


def _refuse(x):
    from complex_wrinkle_fields.pipeline.errors import BakeError

    raise BakeError(f"frame {x} cannot be baked")


def test_a_bug_in_a_worker_arrives_with_its_traceback_and_a_refusal_as_one_line(extension, caplog):
    """An exception in a worker's task reaches the parent whole: a bug is logged at ERROR with the
    worker's traceback, which the re-raised exception carries as a note; a user error (a
    ``CWFError``) is re-raised as it is, one line, and nothing is logged."""
    from complex_wrinkle_fields.pipeline import bake_pool
    from complex_wrinkle_fields.pipeline.errors import BakeError

    pool = bake_pool._Pool(1, None, 1.0, _divide)
    try:
        with caplog.at_level("ERROR", logger=bake_pool.__name__), pytest.raises(ZeroDivisionError) as bug:
            list(pool.ordered(iter([1, 0, 2])))
    finally:
        pool.stop()
    notes = "\n".join(getattr(bug.value, "__notes__", []))
    assert "raised in a bake worker process, on frame 2" in notes and "in _divide" in notes and "1 / x" in notes
    logged = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(logged) == 1 and "ZeroDivisionError" in logged[0] and "in _divide" in logged[0]
    caplog.clear()
    pool = bake_pool._Pool(1, None, 1.0, _refuse)
    try:
        with caplog.at_level("ERROR", logger=bake_pool.__name__), pytest.raises(BakeError, match="^frame 7 cannot be baked$") as user:
            list(pool.ordered(iter([7])))
    finally:
        pool.stop()
    assert not getattr(user.value, "__notes__", None) and not caplog.records


def test_map_frames_written_by_workers_are_one_process_bytes(env, tmp_path):
    """A MAPS bake with ``workers=2`` (``bake_pool.iter_maps``): the workers inherit the baker built
    once in the parent, upsample and write their frames' maps, and send back only the paths; the
    files are byte for byte those of one process.  A worker killed mid-bake is an error, not a hang,
    and the caller's discard leaves no staged frame."""
    _, m, bake_pool, _, Upsampler = env
    from _maps_helpers import cylinder
    from complex_wrinkle_fields.pipeline.maps import CornerFrames, MapBaker, MapInputs, MapSpec
    from complex_wrinkle_fields.pipeline.maps.bake import write_frames
    from complex_wrinkle_fields.solver import TriMesh, plane_wave_keyframe

    V, F, uv, T, sign, N = cylinder(nu=16, nv=6)
    key = plane_wave_keyframe(TriMesh(V, F), direction=(0.5, 0.3, 1.0), wavelength=0.3, amplitude=0.02)
    coarse = [(key.omega, key.z * np.exp(0.6j * k)) for k in range(7)]
    inputs = MapInputs("Tube", MapSpec(resolution=128), "UVMap", uv, 2, frames=CornerFrames(T, sign, N))
    up = Upsampler(V, F, 2)
    files = {}
    for workers in (1, 2):
        baker = MapBaker(inputs, up.faces, tmp_path / f"w{workers}")
        done = []
        write_frames(baker, up, coarse, range(1, 8), workers=workers, progress=lambda i, n: done.append(i))
        assert done == list(range(1, 8))
        baker.commit(list(range(1, 8)))
        files[workers] = {p.name: p.read_bytes() for p in sorted((tmp_path / f"w{workers}").iterdir())}
    assert len(files[1]) == 15 and files[2] == files[1]

    class Dies:  # an upsampler whose third frame kills the worker computing it
        faces, n_vertices = up.faces, up.n_vertices

        def frame(self, omega, z, V=None):
            import os
            import signal

            if np.allclose(z, coarse[2][1]):
                os.kill(os.getpid(), signal.SIGKILL)
            return up.frame(omega, z, V)

    baker = MapBaker(inputs, up.faces, tmp_path / "dead")
    with pytest.raises(bake_pool.WorkerLostError, match=r"a bake worker process died \(pid \d+ \(killed by SIGKILL\)"):
        write_frames(baker, Dies(), coarse, range(1, 8), workers=2)
    baker.discard()
    assert sorted(p.name for p in (tmp_path / "dead").iterdir()) == []
