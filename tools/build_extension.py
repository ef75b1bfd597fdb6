#!/usr/bin/env python3
"""Build the installable extension zips: one per platform and per Python ABI, into ``dist/``.

Steps, for each selected Python ABI (``--python 3.11`` / ``3.13``):

1. ``pip download`` the pinned wheels of every third-party package the add-on imports
   (:data:`PACKAGES`) for each selected platform into ``wheels/py3XY/<platform>/`` (ignored by
   git; skipped when the wheel is already there).
2. Check each wheel's tags (its Python ABI must be the variant's, so a Python-3.13 Blender never
   sees a cp311 wheel next to an abi3 one: that mix makes it refuse the whole extension) and that
   its own dependencies are either bundled too or numpy (which Blender ships).
3. Stage a copy of the extension files (exactly what the source manifest's ``[build]`` section
   lets Blender's builder pick up) in ``build/stage/py3XY/`` with a generated
   ``blender_manifest.toml`` that lists that variant's wheels and its Blender version range.
4. Build with Blender's own builder, ``extension build --split-platforms`` (a ``blender`` binary
   if one is on PATH or given with ``--blender``, else the same tool shipped inside the ``bpy``
   wheel), then run that tool's ``validate`` on each zip.
5. Check each zip (:func:`zip_problems`): its manifest names its platform only and the variant's
   Blender range, it holds exactly the listed wheels, all for its platform and Python, each
   bundled package once, and no venv or cache folder. This is all that is checked of the
   Windows and macOS zips here: no Blender on those systems ran them.

Variants (see README "Which zip"):

- ``py311``: cp311 wheels, ``blender_version_min`` 4.2.0, ``blender_version_max`` 5.1.0
  (official Blender 4.2 LTS to 5.0, which run Python 3.11; ``./dev matrix`` runs the linux zip
  in bpy 4.2.0, 4.2.23, 4.3.0, 4.4.0, 4.5.17 and 5.0.1).
- ``py313``: cp313 wheels (abi3 where that is the only one: libigl's cp312-abi3),
  ``blender_version_min`` 4.3.0, ``blender_version_max`` 5.4.0: official Blender 5.1-5.3
  (``./dev matrix``: bpy 5.1.2, 5.2.4, 5.3.1) and Linux distributions' Blender 4.3+ built with
  Python 3.13 (Debian trixie's 4.3.2, installed by hand). An official 4.3-5.0 (Python 3.11)
  refuses it through the Python-version check Blender derives from the wheel tags. No max
  would claim Blenders nobody ran: raise it when a newer one passes ``./dev matrix``.

Exit status 0 on success; on a missing wheel (no network, no such release) it exits 2 with a
message naming every missing package, version, platform and Python.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MANIFEST = REPO / "blender_manifest.toml"

# Third-party packages the add-on imports (numpy is not bundled: Blender ships it).
PACKAGES: dict[str, str] = {
    "scipy": "1.16.3",
    "libigl": "2.6.3",
    "cvxopt": "1.3.3",
    # the wrinkle maps' image writers (pipeline/maps/writers.py): the ASWF OpenEXR bindings and
    # pypng, a pure-Python PNG writer (one py3-none-any wheel for every platform and Python)
    "OpenEXR": "3.5.3",
    "pypng": "0.20220715.0",
}
# Packages a bundled wheel may depend on without being bundled itself.
PROVIDED_BY_BLENDER = {"numpy"}

# Blender platform -> pip ``--platform`` tags in order of preference (pip prefers earlier ones and
# does not widen a given manylinux/macosx tag to older compatible ones, so they are listed).
# Linux: glibc <= 2.28 (Blender 4.2's own floor). macOS arm64: 12 and older first, so scipy 1.16
# takes its OpenBLAS macOS-12 wheel rather than the Accelerate macOS-14 one; newer tags last, as a
# fallback for packages that have nothing older (cvxopt 1.3.3 has only a macOS-15 arm64 wheel).
# The build log reports the resulting OS floor of each zip.
PLATFORMS: dict[str, list[str]] = {
    "linux-x64": [*(f"manylinux_2_{m}_x86_64" for m in range(28, 16, -1)), "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": [
        "macosx_12_0_arm64", "macosx_11_0_arm64",
        *(f"macosx_{v}_universal2" for v in ("12_0", "11_0", "10_15", "10_9")),
        "macosx_13_0_arm64", "macosx_14_0_arm64", "macosx_15_0_arm64",
    ],
}


@dataclass(frozen=True)
class Variant:
    python: str  # "3.11"
    tag: str  # "py311": zip name suffix and folder name
    blender_min: str
    blender_max: str | None  # exclusive, as in the manifest
    abi_ok: tuple[str, ...]  # acceptable wheel ABI tags

    @property
    def cp(self) -> str:
        return "cp" + self.python.replace(".", "")


VARIANTS: dict[str, Variant] = {
    "3.11": Variant("3.11", "py311", "4.2.0", "5.1.0", ("cp311",)),
    "3.13": Variant("3.13", "py313", "4.3.0", "5.4.0", ("cp313", "abi3")),
}


class BuildError(RuntimeError):
    """A build step failed; the message says what and what to do."""


def log(msg: str) -> None:
    print(f"[build] {msg}", flush=True)


# --------------------------------------------------------------------------------------------
# Wheels
# --------------------------------------------------------------------------------------------


def normalized(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def wheel_tags(path: Path) -> tuple[str, str, str, str, str]:
    """(name, version, python tag, abi tag, platform tag) from a wheel file name."""
    parts = path.name[: -len(".whl")].split("-")
    if len(parts) not in (5, 6):
        raise BuildError(f"{path.name}: not a wheel file name (PEP 427)")
    return parts[0], parts[1], parts[-3], parts[-2], parts[-1]


def find_wheel(folder: Path, package: str, version: str) -> Path | None:
    hits = sorted(folder.glob(f"{normalized(package)}-{version}-*.whl"))
    return hits[0] if hits else None


def pip_download(package: str, version: str, variant: Variant, platform: str, dest: Path) -> str | None:
    """Download one wheel; return None on success or pip's last error lines."""
    dest.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable, "-m", "pip", "download",
        "--only-binary=:all:", "--no-deps", "--disable-pip-version-check", "--quiet",
        "--implementation", "cp",
        "--python-version", variant.python,
        *(arg for tag in PLATFORMS[platform] for arg in ("--platform", tag)),
        "--dest", str(dest),
        f"{package}=={version}",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode == 0:
        return None
    lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
    return " | ".join(lines[-3:]) or f"pip exited {proc.returncode}"


def is_pure(py_tag: str, abi_tag: str, plat_tag: str) -> bool:
    """A pure-Python wheel (``py3-none-any``): it fits every platform and Python 3."""
    return py_tag.startswith("py3") and abi_tag == "none" and plat_tag == "any"


def check_wheel(path: Path, package: str, variant: Variant, platform: str, bundled: set[str]) -> None:
    """Refuse a wheel whose tags or dependencies do not fit the variant."""
    _name, _version, py_tag, abi_tag, plat_tag = wheel_tags(path)
    if is_pure(py_tag, abi_tag, plat_tag):
        pass
    elif abi_tag not in variant.abi_ok:
        raise BuildError(
            f"{path.name}: ABI {abi_tag!r} does not fit Python {variant.python} "
            f"(expected one of {variant.abi_ok}); remove it from {path.parent}"
        )
    if abi_tag == "abi3":
        floor = int(py_tag.removeprefix("cp")[1:])
        if floor > int(variant.python.split(".")[1]):
            raise BuildError(f"{path.name}: abi3 wheel needs Python >= 3.{floor}")
    if WHEEL_OS[platform] not in plat_tag and not is_pure(py_tag, abi_tag, plat_tag):
        raise BuildError(f"{path.name}: platform tag {plat_tag!r} is not {platform}")
    with zipfile.ZipFile(path) as zf:
        meta_name = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
        metadata = zf.read(meta_name).decode("utf-8", "replace")
    for line in metadata.splitlines():
        if not line.startswith("Requires-Dist:"):
            continue
        req = line.split(":", 1)[1].strip()
        if ";" in req and "extra ==" in req.split(";", 1)[1]:
            continue  # optional extras are not installed
        dep = normalized(re.split(r"[\s<>=!~;\[(]", req, maxsplit=1)[0])
        if dep not in bundled and dep not in PROVIDED_BY_BLENDER:
            raise BuildError(
                f"{path.name} requires {req!r}, which is neither bundled nor shipped by Blender; "
                f"add it to PACKAGES in tools/build_extension.py"
            )


def collect_wheels(variant: Variant, platforms: list[str], wheels_dir: Path, offline: bool) -> list[Path]:
    """All wheels of ``variant`` for ``platforms``, downloading the missing ones."""
    bundled = {normalized(p) for p in PACKAGES}
    found: list[Path] = []
    missing: list[str] = []
    for platform in platforms:
        dest = wheels_dir / variant.tag / platform
        for package, version in PACKAGES.items():
            wheel = find_wheel(dest, package, version)
            error = None
            if wheel is None and not offline:
                log(f"downloading {package}=={version} for {platform}, Python {variant.python}")
                error = pip_download(package, version, variant, platform, dest)
                wheel = find_wheel(dest, package, version)
            if wheel is None:
                why = "offline and not in " + str(dest) if offline else (error or "pip found none")
                missing.append(
                    f"{package}=={version} for {platform} ({PLATFORMS[platform][0]}...), Python {variant.python}: {why}"
                )
                continue
            check_wheel(wheel, package, variant, platform, bundled)
            found.append(wheel)
    if missing:
        raise BuildError(
            "missing wheels (needs network access to the Python package index, or the wheel files "
            f"placed in {wheels_dir}/<py3XY>/<platform>/):\n  " + "\n  ".join(missing)
        )
    return found


WHEEL_OS = {"linux-x64": "linux", "windows-x64": "win", "macos-arm64": "macosx"}
# Folders that must never end up in a zip (VCS, venvs, outputs at the top; caches anywhere).
FORBIDDEN_TOP = {".git", ".venv", ".venvs", "build", "dist", "out"}
FORBIDDEN_ANYWHERE = {"site-packages", "__pycache__"}


def zip_problems(zip_path: Path, variant: Variant, platform: str) -> list[str]:
    """What is wrong with one built zip for ``platform`` and ``variant``, as messages (empty: fine).

    Checks what can be checked without that platform's Blender: the manifest inside names only
    ``platform`` and the variant's Blender range; every wheel it lists is in the zip and every
    wheel in the zip is listed; each wheel's tags fit ``platform`` and the variant's Python; each
    bundled package comes exactly once; no venv, cache or VCS folder got in.
    """
    p: list[str] = []
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
        if "blender_manifest.toml" not in names:
            return [f"{zip_path.name}: no blender_manifest.toml at the top"]
        m = tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))
    # --split-platforms keeps the source lists and adds the zip's own in [build.generated],
    # which is what Blender reads.
    generated = m.get("build", {}).get("generated", {})
    platforms, wheels = generated.get("platforms", m.get("platforms")), generated.get("wheels", m.get("wheels", []))
    if platforms != [platform]:
        p.append(f"manifest platforms {platforms}, want [{platform!r}]")
    if (m.get("blender_version_min"), m.get("blender_version_max")) != (variant.blender_min, variant.blender_max):
        p.append(f"manifest Blender range {m.get('blender_version_min')}..{m.get('blender_version_max')}, "
                 f"want {variant.blender_min}..{variant.blender_max}")
    listed = {w.removeprefix("./") for w in wheels}
    inside = {n for n in names if n.endswith(".whl")}
    p += [f"manifest lists {w}, which is not in the zip" for w in sorted(listed - inside)]
    p += [f"{w} is in the zip but not listed in its manifest" for w in sorted(inside - listed)]
    packages: dict[str, int] = {}
    for w in sorted(inside):
        name, _v, py_tag, abi_tag, plat_tag = wheel_tags(Path(w))
        packages[normalized(name)] = packages.get(normalized(name), 0) + 1
        if is_pure(py_tag, abi_tag, plat_tag):
            continue
        if WHEEL_OS[platform] not in plat_tag:
            p.append(f"{w}: platform tag {plat_tag!r} is not {platform}")
        if abi_tag not in variant.abi_ok or (abi_tag == "abi3" and int(py_tag[3:]) > int(variant.python.split(".")[1])):
            p.append(f"{w}: {py_tag}-{abi_tag} does not run on Python {variant.python}")
    want = {normalized(k): 1 for k in PACKAGES}
    if packages != want:
        p.append(f"bundled packages {packages}, want each of {sorted(want)} once")
    bad = sorted(n for n in names if n.split("/")[0] in FORBIDDEN_TOP and "/" in n
                 or FORBIDDEN_ANYWHERE & set(n.split("/")[:-1]))
    if bad:
        p.append(f"{len(bad)} files from folders that must not ship, e.g. {bad[:3]}")
    return [f"{zip_path.name}: {x}" for x in p]


def os_floor(wheels: list[Path]) -> str:
    """The oldest OS the wheels of one zip run on, and the wheel that sets it, e.g. for the README."""
    best: tuple[tuple[int, int], str, str] | None = None
    for wheel in wheels:
        tags = wheel_tags(wheel)[4].split(".")
        versions = []
        for tag in tags:
            if m := re.match(r"manylinux_(\d+)_(\d+)_", tag):
                versions.append(((int(m[1]), int(m[2])), "glibc"))
            elif tag.startswith("manylinux2014"):
                versions.append(((2, 17), "glibc"))
            elif m := re.match(r"macosx_(\d+)_(\d+)_", tag):
                versions.append(((int(m[1]), int(m[2])), "macOS"))
        if versions:
            v, kind = min(versions)  # a wheel with several tags runs from its lowest one
            if best is None or v > best[0]:
                best = (v, kind, wheel.name)
    if best is None:
        return "no OS version floor in the wheel tags"
    return f"needs {best[1]} >= {best[0][0]}.{best[0][1]} ({best[2]})"


# --------------------------------------------------------------------------------------------
# Staging and manifest
# --------------------------------------------------------------------------------------------


def exclude_patterns(manifest: dict) -> list[str]:
    build = manifest.get("build", {})
    if "paths" in build:
        raise BuildError("blender_manifest.toml [build] uses 'paths'; this script expects paths_exclude_pattern")
    return list(build.get("paths_exclude_pattern", []))


def _excluded(rel: str, is_dir: bool, patterns: list[str]) -> bool:
    """A conservative pre-filter so staging does not copy .venv/.git/wheels (hundreds of MB).

    The builder applies the manifest's exclude patterns itself on the staged copy (the patterns
    are kept in the generated manifest), so this only has to never drop a file it would keep:
    it handles the two pattern shapes the manifest uses, ``/dir/`` anchored and ``name/``.
    """
    name = rel.rsplit("/", 1)[-1]
    for pat in patterns:
        if pat.startswith("/") and pat.endswith("/") and is_dir and rel == pat.strip("/"):
            return True
        if not pat.startswith("/") and pat.endswith("/") and is_dir and name == pat.rstrip("/"):
            return True
    return False


def stage_sources(stage: Path, patterns: list[str]) -> None:
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    # Never staged: the downloads and outputs of this script and git's/tools' private folders.
    always_skip = {".git", ".venv", ".venvs", "wheels", "build", "dist"}
    for root, dirs, files in os.walk(REPO):
        rel_root = os.path.relpath(root, REPO)
        rel_root = "" if rel_root == "." else rel_root.replace(os.sep, "/")
        keep = []
        for d in dirs:
            rel = f"{rel_root}/{d}" if rel_root else d
            if (not rel_root and d in always_skip) or _excluded(rel, True, patterns):
                continue
            keep.append(d)
        dirs[:] = keep
        for f in files:
            rel = f"{rel_root}/{f}" if rel_root else f
            if rel == "blender_manifest.toml":
                continue
            src = Path(root) / f
            if src.is_symlink() and not src.exists():
                continue
            dst = stage / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)


def _toml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string for these values


def generated_manifest(source_text: str, variant: Variant, platforms: list[str], wheel_rel: list[str]) -> str:
    """The source manifest with this variant's wheels, platforms and Blender version range."""
    text = source_text
    for key in ("blender_version_max", "wheels"):
        if re.search(rf"^{key}\s*=", text, flags=re.M):
            raise BuildError(f"blender_manifest.toml must not set {key}: the build script generates it")
    text, n = re.subn(
        r'^blender_version_min\s*=.*$',
        f"blender_version_min = {_toml_str(variant.blender_min)}"
        + (f"\nblender_version_max = {_toml_str(variant.blender_max)}" if variant.blender_max else ""),
        text,
        count=1,
        flags=re.M,
    )
    if n != 1:
        raise BuildError("blender_manifest.toml has no blender_version_min line")
    text, n = re.subn(
        r"^platforms\s*=.*$",
        "platforms = [" + ", ".join(_toml_str(p) for p in platforms) + "]",
        text,
        count=1,
        flags=re.M,
    )
    if n != 1:
        raise BuildError("blender_manifest.toml has no one-line platforms = [...]")
    wheels_block = (
        f"\n# Generated by tools/build_extension.py for Python {variant.python} ({variant.tag}).\n"
        "wheels = [\n" + "".join(f"  {_toml_str(w)},\n" for w in wheel_rel) + "]\n"
    )
    first_table = re.search(r"^\[", text, flags=re.M)
    pos = first_table.start() if first_table else len(text)
    text = text[:pos].rstrip("\n") + "\n" + wheels_block + "\n" + text[pos:]
    # Re-read what we wrote: a wrong edit must fail here, not in Blender.
    data = tomllib.loads(text)
    assert data["wheels"] == wheel_rel and data["platforms"] == platforms
    assert data["blender_version_min"] == variant.blender_min
    assert data.get("blender_version_max") == variant.blender_max
    return text


def tree_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = path.relative_to(folder).as_posix()
        st = path.stat()
        h.update(rel.encode())
        if path.suffix == ".whl":
            # Wheels are immutable downloads named by content (version + tags): name + size is enough.
            h.update(str(st.st_size).encode())
        else:
            h.update(path.read_bytes())
    return h.hexdigest()


# --------------------------------------------------------------------------------------------
# Blender's builder
# --------------------------------------------------------------------------------------------


def extension_tool(blender: str | None) -> list[str]:
    """The command prefix of Blender's extension CLI (``build``/``validate`` follow it)."""
    exe = blender or os.environ.get("BLENDER") or shutil.which("blender")
    if exe:
        return [exe, "--factory-startup", "--command", "extension"]
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise BuildError(
            "no Blender extension builder: no 'blender' on PATH (or --blender/$BLENDER) and no bpy "
            "module in this Python; run './dev build' (it uses the project's .venv with bpy)"
        )
    hits = glob.glob(
        os.path.join(os.path.dirname(spec.origin), "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
    )
    if not hits:
        raise BuildError(f"bpy at {spec.origin} has no scripts/addons_core/bl_pkg/cli/blender_ext.py")
    return [sys.executable, sorted(hits)[-1]]


def run_tool(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    out = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0 or "FATAL_ERROR" in out:  # the tool exits 1 on any build/validate error
        raise BuildError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{out}")
    return out


def build_variant(
    variant: Variant,
    platforms: list[str],
    *,
    wheels_dir: Path,
    dist: Path,
    tool: list[str],
    offline: bool,
    validate: bool,
) -> list[Path]:
    source_text = MANIFEST.read_text(encoding="utf-8")
    manifest = tomllib.loads(source_text)
    wheels = collect_wheels(variant, platforms, wheels_dir, offline)

    stage = REPO / "build" / "stage" / variant.tag
    stage_sources(stage, exclude_patterns(manifest))
    wheel_rel = []
    for wheel in wheels:
        if f"./wheels/{wheel.name}" in wheel_rel:  # a pure-Python wheel: once for every platform
            continue
        dst = stage / "wheels" / wheel.name
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(wheel, dst)
        except OSError:
            shutil.copy2(wheel, dst)
        wheel_rel.append(f"./wheels/{wheel.name}")
    text = generated_manifest(source_text, variant, platforms, wheel_rel)
    (stage / "blender_manifest.toml").write_text(text, encoding="utf-8")

    base = f"{manifest['id']}-{manifest['version']}-{variant.tag}"
    outputs = [dist / f"{base}-{p.replace('-', '_')}.zip" for p in platforms]
    digest = tree_digest(stage)
    stamp = dist / f".{base}.inputs"
    if all(o.exists() for o in outputs) and stamp.exists() and stamp.read_text().split() == [digest, *map(str, platforms)]:
        log(f"{variant.tag}: up to date ({', '.join(o.name for o in outputs)})")
    else:
        dist.mkdir(parents=True, exist_ok=True)
        log(f"{variant.tag}: building {', '.join(platforms)} with {' '.join(tool[:-2] if tool[-1] == 'extension' else tool)}")
        out = run_tool([*tool, "build", "--source-dir", str(stage), "--output-filepath", str(dist / f"{base}.zip"), "--split-platforms"])
        print(out)
        missing = [o for o in outputs if not o.exists()]
        if missing:
            raise BuildError(f"the builder did not write {', '.join(map(str, missing))}")
        stamp.write_text(" ".join([digest, *platforms]) + "\n")
    if validate:
        for o in outputs:
            out = run_tool([*tool, "validate", str(o)])
            log(f"validate {o.name}: {out.splitlines()[-1] if out else '(no output)'}")
    problems = [x for o, platform in zip(outputs, platforms, strict=True) for x in zip_problems(o, variant, platform)]
    if problems:
        raise BuildError("the built zips fail their checks:\n  " + "\n  ".join(problems))
    for o, platform in zip(outputs, platforms, strict=True):
        floor = os_floor([w for w in wheels if w.parent.name == platform])
        log(f"{o.name}: {o.stat().st_size / 1e6:.1f} MB; {floor}")
    return outputs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--platform", action="append", choices=sorted(PLATFORMS), help="repeatable; default: all")
    ap.add_argument("--python", action="append", choices=sorted(VARIANTS), help="repeatable; default: all")
    ap.add_argument("--wheels-dir", type=Path, default=REPO / "wheels", help="download cache (default: wheels/)")
    ap.add_argument("--dist", type=Path, default=REPO / "dist", help="output folder (default: dist/)")
    ap.add_argument("--blender", help="a Blender binary to build/validate with (default: blender on PATH, else bpy's tool)")
    ap.add_argument("--offline", action="store_true", help="never call pip; fail if a wheel is not in --wheels-dir")
    ap.add_argument("--no-validate", action="store_true")
    args = ap.parse_args(argv)

    platforms = [p for p in PLATFORMS if p in (args.platform or PLATFORMS)]
    variants = [VARIANTS[v] for v in VARIANTS if v in (args.python or VARIANTS)]
    lock = build_lock()
    try:
        tool = extension_tool(args.blender)
        for variant in variants:
            build_variant(
                variant,
                platforms,
                wheels_dir=args.wheels_dir.resolve(),
                dist=args.dist.resolve(),
                tool=tool,
                offline=args.offline,
                validate=not args.no_validate,
            )
    except BuildError as ex:
        print(f"build_extension: error: {ex}", file=sys.stderr)
        return 2
    finally:
        lock.close()
    return 0


def build_lock():
    """Serialise builds: several developers (and their test runs) share one working tree, and a
    build re-creates build/stage/ that another build may be zipping."""
    path = REPO / "build" / ".build.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = open(path, "w")  # held (and locked) until main() returns
    try:
        import fcntl
    except ImportError:  # Windows: no locking, builds there are one developer's own
        return fh
    fcntl.flock(fh, fcntl.LOCK_EX)
    return fh


if __name__ == "__main__":
    sys.exit(main())
