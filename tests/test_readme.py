"""The README's solver example runs as printed."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_solver_example_runs() -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)
    code = [b for b in blocks if "from solver import" in b]
    assert len(code) == 1, "the README should hold one solver example"
    env: dict = {}
    exec(compile(code[0], "README.md", "exec"), env)  # noqa: S102 - our own documentation
    surface, up = env["surface"], env["up"]
    assert surface.shape == (up.n_vertices, 3) and np.isfinite(surface).all()
    assert env["guide"].info["converged"]
