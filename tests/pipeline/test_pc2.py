"""PC2 writer/reader: exact layout, atomic writes, clear errors."""

from __future__ import annotations

import struct

import numpy as np
import pytest


@pytest.fixture(scope="module")
def pc2(extension):
    from complex_wrinkle_fields.pipeline import pc2 as mod

    return mod


def _frames(n_frames: int, n_verts: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.standard_normal((n_verts, 3)) for _ in range(n_frames)]


def test_header_and_layout_byte_exact(pc2, tmp_path):
    frames = _frames(4, 7)
    path = tmp_path / "a.pc2"
    h = pc2.write_pc2(path, iter(frames), start=10.0, sampling=1.0)
    raw = path.read_bytes()
    assert len(raw) == 32 + 4 * 7 * 12 == h.file_size
    magic, version, n_verts, start, sampling, n_frames = struct.unpack("<12siiffi", raw[:32])
    assert (magic, version, n_verts, start, sampling, n_frames) == (b"POINTCACHE2\0", 1, 7, 10.0, 1.0, 4)
    body = np.frombuffer(raw[32:], dtype="<f4").reshape(4, 7, 3)
    np.testing.assert_array_equal(body, np.asarray(frames, dtype=np.float32))
    header, data = pc2.read_pc2(path)
    assert header == h
    np.testing.assert_array_equal(data, body)
    _, data2 = pc2.read_pc2(path, mmap=False)
    np.testing.assert_array_equal(data2, body)


def test_failure_leaves_nothing_and_keeps_previous(pc2, tmp_path):
    path = tmp_path / "b.pc2"
    pc2.write_pc2(path, _frames(2, 5))
    before = path.read_bytes()

    def broken():
        yield np.zeros((5, 3))
        raise RuntimeError("upsampler died")

    with pytest.raises(RuntimeError, match="upsampler died"):
        pc2.write_pc2(path, broken(), n_verts=5)
    assert path.read_bytes() == before  # the old cache is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.pc2"]  # no temporary left


def test_bad_frames_are_refused(pc2, tmp_path):
    path = tmp_path / "c.pc2"
    with pytest.raises(ValueError, match=r"frame 1: expected positions of shape \(5, 3\)"):
        pc2.write_pc2(path, [np.zeros((5, 3)), np.zeros((4, 3))])
    bad = np.zeros((5, 3))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite position at vertex 3"):
        pc2.write_pc2(path, [bad])
    with pytest.raises(ValueError, match="no frames"):
        pc2.write_pc2(path, [])
    with pytest.raises(ValueError, match="3 frames written, 4 expected"):
        pc2.write_pc2(path, _frames(3, 5), expected_frames=4)
    assert list(tmp_path.iterdir()) == []


def test_unwritable_folder_is_a_clear_oserror(pc2, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")  # a folder path under a regular file cannot exist, even for root
    with pytest.raises(OSError, match="cannot write point cache .*is not a folder|does not exist"):
        pc2.PC2Writer(blocker / "sub" / "x.pc2", 3)
    with pytest.raises(OSError, match="is not a folder"):
        pc2.PC2Writer(blocker / "x.pc2", 3)


def test_reader_checks_magic_and_size(pc2, tmp_path):
    path = tmp_path / "d.pc2"
    pc2.write_pc2(path, _frames(3, 4))
    raw = path.read_bytes()
    (tmp_path / "trunc.pc2").write_bytes(raw[:-12])
    with pytest.raises(ValueError, match="header says 3 frames x 4 vertices"):
        pc2.read_pc2_header(tmp_path / "trunc.pc2")
    (tmp_path / "magic.pc2").write_bytes(b"POINTCACHE3\0" + raw[12:])
    with pytest.raises(ValueError, match="not a PC2 file"):
        pc2.read_pc2_header(tmp_path / "magic.pc2")
    (tmp_path / "short.pc2").write_bytes(raw[:20])
    with pytest.raises(ValueError, match="too short"):
        pc2.read_pc2_header(tmp_path / "short.pc2")
