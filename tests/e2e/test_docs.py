"""The documentation holds: its code examples run as printed, and every relative link (to a page,
an anchor in it, or an image) resolves."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
PIPELINE = REPO / "docs" / "pipeline.md"


def _python_blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)


def test_solver_example_runs() -> None:
    code = [b for b in _python_blocks(PIPELINE) if "from solver import" in b]
    assert len(code) == 1, "the pipeline guide should hold one solver example"
    env: dict = {}
    exec(compile(code[0], str(PIPELINE), "exec"), env)  # noqa: S102 - our own documentation
    surface, up = env["surface"], env["up"]
    assert surface.shape == (up.n_vertices, 3) and np.isfinite(surface).all()
    assert env["guide"].info["converged"]


def test_api_example_runs(factory_scene, registered_extension) -> None:
    """The scripting example, with the installed extension's package name replaced by the source
    tree's."""
    code = [b for b in _python_blocks(PIPELINE) if "cwf_addon import api as cwf" in b and "cwf.generate(" in b]
    assert len(code) == 1, "the pipeline guide should hold one API example"
    src = code[0].replace("bl_ext.user_default.complex_wrinkle_fields", registered_extension.__name__)
    env: dict = {}
    exec(compile(src, str(PIPELINE), "exec"), env)  # noqa: S102 - our own documentation
    res, ball = env["res"], env["ball"]
    assert (res.object.name, res.n_frames, res.n_vertices) == ("Ball_CWF", 49, 642)
    assert len(res.object.data.shape_keys.key_blocks) == 50 and ball.cwf.solve_current
    assert factory_scene.context.view_layer.objects.active is None


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    out = set()
    for line in page.read_text(encoding="utf-8").splitlines():
        if m := re.match(r"#+ (.*)", line):
            out.add(re.sub(r"[^\w\- ]", "", m[1].strip().lower()).replace(" ", "-"))
    return out


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page: Path) -> None:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)  # not in code
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue  # an absolute URL
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target}: no file {dest}")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading '#{anchor}' in {dest.name}")
    assert not bad, f"{page.name}: broken links:\n" + "\n".join(bad)
