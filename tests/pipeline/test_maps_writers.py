"""pipeline.maps.writers: map file names, EXR and PNG round trips (bottom row first in memory, top
row first in the file), and the staged, all-or-nothing map sequence: a commit swaps the whole
sequence in or moves nothing, a discard leaves the previous maps, a failed write leaves no part.

(MapBaker's use of it, with real wrinkles, a full disk and farm chunks, is in test_maps_bake.py.)"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest


@pytest.fixture(scope="module")
def w(extension):
    from complex_wrinkle_fields.pipeline.maps import writers

    return writers


@pytest.fixture(scope="module")
def BakeError(extension):
    from complex_wrinkle_fields.pipeline.errors import BakeError

    return BakeError


def test_file_names(w):
    assert w.safe_name("Cloth.001") == "Cloth.001" and w.safe_name("my shirt/ä") == "my_shirt__"
    assert w.safe_name("...") == "object" and w.safe_name(".hidden.") == "hidden"
    assert w.map_file_name("Ball", "height", 7) == "Ball_height.0007.exr"
    assert w.map_file_name("Ball", "normal", -3) == "Ball_normal.-003.png"
    assert w.sidecar_name("my ball") == "my_ball_maps.json"


@pytest.mark.parametrize("half", [True, False])
def test_exr_round_trip_keeps_the_row_order_and_the_precision(w, tmp_path, half):
    img = np.linspace(-0.3, 0.7, 6 * 5, dtype=np.float64).reshape(6, 5)
    w.write_exr(tmp_path / "h.exr", img, half=half)
    back = w.read_exr(tmp_path / "h.exr")
    assert back.shape == (6, 5) and back.dtype == np.float32
    np.testing.assert_allclose(back, img, atol=1e-3 if half else 1e-7)
    assert back[0, 0] < back[-1, -1]  # bottom row first, as written
    if half:
        assert not np.allclose(back, img, atol=1e-6)  # float16 really


def test_png_round_trip_in_8_and_16_bits_and_the_file_is_top_row_first(w, tmp_path):
    rng = np.random.default_rng(0)
    for dt in (np.uint8, np.uint16):
        rgb = rng.integers(0, np.iinfo(dt).max, (4, 7, 3), endpoint=True).astype(dt)
        w.write_png(tmp_path / f"n{dt.__name__}.png", rgb)
        back = w.read_png(tmp_path / f"n{dt.__name__}.png")
        assert back.dtype == dt
        np.testing.assert_array_equal(back, rgb)
    import png  # pypng reads rows top first: the file's first row is the image's last

    rgb8 = rng.integers(0, 255, (4, 7, 3)).astype(np.uint8)
    w.write_png(tmp_path / "o.png", rgb8)
    with open(tmp_path / "o.png", "rb") as fh:
        first = np.asarray(next(iter(png.Reader(file=fh).asDirect()[2])), dtype=np.uint8)
    np.testing.assert_array_equal(first, rgb8[-1].ravel())
    with pytest.raises(ValueError, match=r"rgb must be \(R, C, 3\) uint8 or uint16, got \(4, 7\) float64"):
        w.write_png(tmp_path / "bad.png", np.zeros((4, 7)))


def _stage(seq, frames, text="new"):
    for f in frames:
        for kind in seq.maps:
            seq.write(kind, f, lambda p, t: p.write_text(t), f"{text} {kind} {f}")


def test_a_commit_swaps_in_the_whole_sequence_and_removes_the_previous_one(w, tmp_path):
    out = tmp_path / "maps"
    a = w.MapSequence(out, "Ball", ["height", "normal"])
    _stage(a, [1, 2, 3], "old")
    files = a.commit([1, 2, 3], {"source": "Ball"})
    assert [p.name for p in files][-1] == "Ball_maps.json" and len(files) == 7
    (out / "Other_height.0001.exr").write_text("another object's")
    (out / "Ball_height.0009.exr").write_text("a stray frame named like Ball's")
    b = w.MapSequence(out, "Ball", ["height"])
    _stage(b, [2])
    b.commit([2], {"source": "Ball"})
    assert sorted(p.name for p in out.iterdir()) == ["Ball_height.0002.exr", "Ball_maps.json", "Other_height.0001.exr"]
    assert (out / "Ball_height.0002.exr").read_text() == "new height 2"
    doc = json.loads((out / "Ball_maps.json").read_text())
    assert doc == {"files": ["Ball_height.0002.exr"], "source": "Ball"}


def test_an_incomplete_sequence_moves_nothing_and_a_discard_leaves_the_previous_maps(w, tmp_path, BakeError):
    out = tmp_path / "maps"
    a = w.MapSequence(out, "Ball", ["height"])
    _stage(a, [1, 2], "old")
    a.commit([1, 2], {})
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    b = w.MapSequence(out, "Ball", ["height", "normal"])
    _stage(b, [1])
    b.write("height", 2, lambda p: p.write_text("x"))
    with pytest.raises(BakeError, match=r"incomplete: 1 files missing \(first: Ball_normal.0002.png\)"):
        b.commit([1, 2], {})
    assert {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")} == before
    b.discard()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no staging folder left either


def test_a_failed_write_leaves_no_partial_file(w, tmp_path, BakeError):
    seq = w.MapSequence(tmp_path, "Ball", ["height"])

    def full_disk(path):
        path.write_bytes(b"half a file")
        raise OSError(28, "No space left on device")

    with pytest.raises(BakeError, match=r"Cannot write the map Ball_height.0004.exr to .*No space left on device"):
        seq.write("height", 4, full_disk)
    assert list(seq.staging.iterdir()) == []

    def bug(path):
        path.write_bytes(b"x")
        raise KeyError("a bug is not a BakeError")

    with pytest.raises(KeyError):
        seq.write("height", 4, bug)
    assert list(seq.staging.iterdir()) == []


def test_folders_that_cannot_hold_maps_are_refused(w, tmp_path, BakeError):
    (tmp_path / "file").write_text("x")
    with pytest.raises(BakeError, match="Cannot create the map folder"):
        w.MapSequence(tmp_path / "file" / "maps", "Ball", ["height"])
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        (ro / ".Ball_maps.staging").mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(BakeError, match="is not writable"):
                w.MapSequence(ro, "Ball", ["height"])
        finally:
            ro.chmod(0o700)


def test_the_previous_files_are_its_frames_and_what_its_sidecar_lists(w, tmp_path):
    out = tmp_path
    for n in ("Ball_height.0001.exr", "Ball_normal.-002.png", "Ball_height.01.exr", "Ballx_height.0001.exr", "listed.exr"):
        (out / n).write_text("x")
    (out / "Ball_maps.json").write_text(json.dumps({"files": ["listed.exr", "../outside.exr", "gone.exr", 3]}))
    seq = w.MapSequence(out, "Ball", ["height"])
    assert seq.previous_files() == ["Ball_height.0001.exr", "Ball_height.01.exr", "Ball_normal.-002.png", "listed.exr",
                                    "Ball_maps.json"]
    (out / "Ball_maps.json").write_text("{not json")
    assert seq.previous_files()[-1] == "Ball_maps.json" and "listed.exr" not in seq.previous_files()
