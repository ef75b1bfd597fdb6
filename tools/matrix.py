#!/usr/bin/env python3
"""The Blender matrix: every Blender the manifests claim, each running the built linux zip.

Run it as ``./dev matrix [VERSION...]`` (or ``./dev test --matrix``): ``./dev`` creates one pinned
venv per Blender (``venvs`` below lists them), builds the linux zips, then calls ``run``. For each
Blender, ``tests/blender_install_check.py ZIP --workflow DIR`` runs in a fresh bpy process with
throw-away user folders: install from the zip, enable, register, a small generate / edit /
solve / bake / playback through the installed operators, disable, re-enable, disable.
``tests/matrix/verdict.py`` judges each result, so a failure in one Blender shows on its own line.

Prints one line per Blender (version, Python, numpy, what ran, PASS/FAIL, seconds) and writes
the same as JSON to ``out/matrix.json``. Exit status 1 if any Blender failed.

    tools/matrix.py venvs [VERSION...]          "version venv-dir python requirement constraints"
    tools/matrix.py run VERSION=PYTHON [...]    run those, PYTHON being the venv's interpreter
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CHECK = REPO / "tests" / "blender_install_check.py"
sys.path.insert(0, str(REPO / "tests" / "matrix"))
import verdict  # noqa: E402


@dataclass(frozen=True)
class Blender:
    version: str  # the bpy release
    python: str
    note: str = ""

    @property
    def venv(self) -> str:  # the two test venvs of ./dev test are reused for their Blenders
        return {"5.0.1": ".venv", "5.3.1": ".venvs/bpy53"}.get(self.version, f".venvs/bpy-{self.version}")

    @property
    def requirement(self) -> str:
        special = {"5.0.1": "tools/requirements-dev.txt", "5.3.1": "tools/requirements-bpy53.txt"}
        return special.get(self.version, f"bpy=={self.version}")

    @property
    def constraints(self) -> str:
        return {"3.11": "tools/constraints.txt", "3.13": "tools/constraints-py313.txt"}[self.python]

    @property
    def zip_tag(self) -> str:
        return "py" + self.python.replace(".", "")


# Every minor line the manifests claim (tools/build_extension.py VARIANTS), newest patch of each,
# plus the py311 range's floor. numpy: 1.26.4 on 3.11 (what these Blenders ship), 2.5.5 on 3.13.
BLENDERS = [
    Blender("4.2.0", "3.11", "4.2 LTS, the py311 manifests' floor"),
    Blender("4.2.23", "3.11", "4.2 LTS"),
    Blender("4.3.0", "3.11"),
    Blender("4.4.0", "3.11"),
    Blender("4.5.17", "3.11", "4.5 LTS"),
    Blender("5.0.1", "3.11"),
    Blender("5.1.2", "3.13"),
    Blender("5.2.4", "3.13"),
    Blender("5.3.1", "3.13"),
]
BY_VERSION = {b.version: b for b in BLENDERS}


def select(versions: list[str]) -> list[Blender]:
    unknown = [v for v in versions if v not in BY_VERSION]
    if unknown:
        sys.exit(f"matrix: unknown Blender {', '.join(unknown)}; known: {', '.join(BY_VERSION)}")
    return [BY_VERSION[v] for v in versions] if versions else BLENDERS


def zip_path(blender: Blender) -> Path:
    m = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))
    return REPO / "dist" / f"{m['id']}-{m['version']}-{blender.zip_tag}-linux_x64.zip"


def run_one(blender: Blender, python: str, work: Path) -> dict:
    """Install-and-workflow check of ``blender``'s zip under ``python``; one result row."""
    user, job = work / "user", work / "job"
    job.mkdir(parents=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("BLENDER_USER_")}
    env.update(BLENDER_USER_RESOURCES=str(user), BLENDER_USER_EXTENSIONS=str(user / "extensions"),
               BLENDER_USER_CONFIG=str(user / "config"), BLENDER_USER_SCRIPTS=str(user / "scripts"))
    row = {"blender": blender.version, "python": blender.python, "zip": zip_path(blender).name, "note": blender.note}
    t = time.perf_counter()
    try:
        proc = subprocess.run([python, str(CHECK), str(zip_path(blender)), "--workflow", str(job)], env=env,
                              cwd=work, capture_output=True, text=True, timeout=900)
        out = proc.stdout + proc.stderr
    except subprocess.TimeoutExpired as exc:
        out = f"timed out after {exc.timeout} s"
    row["seconds"] = round(time.perf_counter() - t, 1)
    lines = [ln for ln in out.splitlines() if ln.startswith("CWF_RESULT ")]
    res = json.loads(lines[-1].removeprefix("CWF_RESULT ")) if lines else {"fatal": f"no result:\n{out[-2000:]}"}
    probe = subprocess.run([python, "-c", "import numpy; print(numpy.__version__)"], capture_output=True, text=True)
    row["numpy"] = probe.stdout.strip() or "?"
    problems = verdict.install_problems(res, str(user)) + verdict.workflow_problems(res) + verdict.own_warnings(res)
    if res.get("python") not in (None, [int(x) for x in blender.python.split(".")]):
        problems.append(f"ran on Python {res['python']}, want {blender.python}")
    if res.get("blender") not in (None, [int(x) for x in blender.version.split(".")]):
        problems.append(f"ran in Blender {res['blender']}, want {blender.version} (venv {blender.venv} is stale?)")
    wf = res.get("workflow", {})
    row["ran"] = ["install", "enable"] + wf.get("steps", []) + (["disable", "re-enable", "disable"] if "disabled" in res else [])
    row["workflow_seconds"] = wf.get("seconds", {})
    row["fine_vertices"] = wf.get("pc2_vertices")
    row["problems"] = problems
    row["other_warnings"] = verdict.other_warnings(res)
    row["deprecation_lines"] = sorted({ln.strip() for ln in out.splitlines() if "deprecat" in ln.lower()})
    row["passed"] = not problems
    return row


def print_row(row: dict) -> None:
    status = "PASS" if row["passed"] else "FAIL"
    print(f"Blender {row['blender']:<7} Python {row['python']}  numpy {row['numpy']:<7} {row['zip']:<45} "
          f"{status}  {row['seconds']:6.1f} s  ran: {', '.join(row['ran'])}", flush=True)
    for p in row["problems"]:
        print(f"    problem: {p}")
    for w in row["other_warnings"] + row["deprecation_lines"]:
        print(f"    note: {w}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("venvs").add_argument("versions", nargs="*")
    run = sub.add_parser("run")
    run.add_argument("pairs", nargs="+", metavar="VERSION=PYTHON")
    run.add_argument("--json", type=Path, default=REPO / "out" / "matrix.json")
    args = ap.parse_args(argv)
    if args.cmd == "venvs":
        for b in select(args.versions):
            print(b.version, b.venv, b.python, b.requirement, b.constraints)
        return 0
    pairs = [p.split("=", 1) for p in args.pairs]
    rows = []
    with tempfile.TemporaryDirectory(prefix="cwf-matrix-") as tmp:
        for (version, python), blender in zip(pairs, select([v for v, _ in pairs]), strict=True):
            if not zip_path(blender).is_file():
                sys.exit(f"matrix: {zip_path(blender)} is missing: run ./dev build --platform linux-x64")
            rows.append(run_one(blender, python, Path(tmp) / version))
            print_row(rows[-1])
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    failed = [r["blender"] for r in rows if not r["passed"]]
    print(f"matrix: {len(rows) - len(failed)} passed, {len(failed)} failed" + (f" ({', '.join(failed)})" if failed else "")
          + f"; JSON in {args.json.relative_to(REPO) if args.json.is_relative_to(REPO) else args.json}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
