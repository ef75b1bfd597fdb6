"""``./dev demo`` (``tools/demo.py``), the headless main job, small: scene, wrinkles, edit, solve, PC2
bake and renders end to end in a fresh process; its summary says what it made and the files are there."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_a_small_demo_runs_end_to_end(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, str(REPO / "tools" / "demo.py"), "--out", str(out), "--subdivisions", "3", "--frames", "5",
         "--renders", "2", "--resolution", "64x48", "--samples", "1", "--levels", "1", "--guide-frames", "3",
         "--gif-width", "0"],
        capture_output=True, text=True, timeout=900, cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("demo: OK in "), last
    start = r.stdout.rindex("\n{\n") + 1  # the JSON summary printed just before that line
    summary = json.loads(r.stdout[start:r.stdout.rindex("\n}") + 2])
    assert Path(summary["blend"]) == out / "demo.blend" and (out / "demo.blend").is_file()
    caches = sorted((out / "cwf_cache").glob("*.pc2"))
    assert len(caches) == 1 and caches[0].stat().st_size > 0
    renders = [Path(p) for p in summary["renders"]]
    assert len(renders) == 2 and all(p.is_file() and p.suffix == ".png" for p in renders)
    assert sorted(p.name for p in (out / "frames").glob("*.png")) == sorted(p.name for p in renders)
    if summary.get("gif"):
        assert Path(summary["gif"]).read_bytes()[:6] in (b"GIF87a", b"GIF89a")
