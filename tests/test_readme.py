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


def test_readme_api_example_runs(factory_scene, registered_extension) -> None:
    """The README's scripting example, with the installed extension's package name replaced by the
    source tree's."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)
    code = [b for b in blocks if "cwf_addon import api as cwf" in b and "cwf.generate(" in b]
    assert len(code) == 1, "the README should hold one API example"
    src = code[0].replace("bl_ext.user_default.complex_wrinkle_fields", registered_extension.__name__)
    env: dict = {}
    exec(compile(src, "README.md", "exec"), env)  # noqa: S102 - our own documentation
    res, ball = env["res"], env["ball"]
    assert (res.object.name, res.n_frames, res.n_vertices) == ("Ball_CWF", 49, 642)
    assert len(res.object.data.shape_keys.key_blocks) == 50 and ball.cwf.solve_current
    assert factory_scene.context.view_layer.objects.active is None
