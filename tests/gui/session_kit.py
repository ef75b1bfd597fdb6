"""What the real-UI sessions share (``workflow_session.py``, ``rig_session.py``,
``cloth_session.py``, ``stack_session.py``; run inside Blender's full UI, see ``run_session.sh``): the extension's
module name, its modules, the 3D viewport and a context over it, and the log and check lines the
runners grep (``<PREFIX> OK``, ``<PREFIX> FAIL``)."""

import importlib
import os
import sys
import traceback

import bpy

EXT = "bl_ext.user_default.complex_wrinkle_fields"


class Log:
    """``log(*a)`` prints one ``prefix`` line; ``check(cond, what)`` logs it as OK or FAIL, sets
    ``S["rc"] = 1`` on a failure and appends ``[cond, what]`` to ``S["checks"]`` when ``S`` has it."""

    def __init__(self, prefix: str, S: dict) -> None:
        self.prefix, self.S = prefix, S

    def log(self, *a) -> None:
        print(self.prefix, *a, flush=True)

    def check(self, cond, what: str) -> None:
        self.log(("OK   " if cond else "FAIL ") + what)
        if "checks" in self.S:
            self.S["checks"].append([bool(cond), what])
        if not cond:
            self.S["rc"] = 1


def mod(name: str):
    """The installed extension's module ``name`` (``cwf_addon.api``, ...)."""
    return importlib.import_module(f"{EXT}.{name}")


def view3d():
    """``(window, area, WINDOW region, UI region)`` of the first 3D viewport."""
    win = bpy.context.window_manager.windows[0]
    for area in win.screen.areas:
        if area.type == "VIEW_3D":
            region = next(r for r in area.regions if r.type == "WINDOW")
            ui = next(r for r in area.regions if r.type == "UI")
            return win, area, region, ui
    raise RuntimeError("no 3D viewport")


def ctx():
    """A context override over the 3D viewport (for operators that need one)."""
    win, area, region, _ = view3d()
    return bpy.context.temp_override(window=win, area=area, region=region)


def open_wrinkles_tab(S: dict, check, next_step: str, settle: float) -> float:
    """One timer tick of opening the sidebar on the Wrinkles tab as a user would (Ctrl+wheel over
    its tab strip; ``S["cycles"]`` counts the tries, at most 15): when it is open (or the tries are
    spent) ``check`` says so and ``S["step"]`` becomes ``next_step``.  Returns the delay to the next
    tick (``settle`` once done)."""
    win, area, _, ui = view3d()
    area.spaces.active.show_region_ui = True
    if ui.active_panel_category == "Wrinkles" or S["cycles"] > 14:
        check(ui.active_panel_category == "Wrinkles", "sidebar tab 'Wrinkles'")
        S["step"] = next_step
        return settle
    x, y = ui.x + ui.width - 6, ui.y + ui.height // 2
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)
    S["cycles"] += 1
    return 0.3


def op(fn, *a, **kw):
    """Call an operator over the 3D viewport as a click or a script does (pass ``"INVOKE_DEFAULT",
    True`` for the UI's undo step); an error report raises: return its text instead."""
    try:
        with ctx():
            return fn(*a, **kw)
    except RuntimeError as exc:
        return str(exc)


def grab(path: str, box=None, width: int = 0) -> str:
    """Screenshot the X screen to ``path`` (ImageMagick ``import``), cropped to ``box`` (a region
    or an area: its ``x, y, width, height`` in window pixels, y from the bottom), scaled to
    ``width`` pixels wide if given.  Returns a short status for the log."""
    import subprocess

    cmd = ["import", "-window", "root"]
    if box is not None:
        top = view3d()[0].height - box.y - box.height
        cmd += ["-crop", f"{box.width}x{box.height}+{box.x}+{top}", "+repage", "-strip"]
    if width:
        cmd += ["-resize", f"{width}x"]
    p = subprocess.run([*cmd, path], capture_output=True, text=True)
    return f"{path} rc {p.returncode} {p.stderr.strip()[:200]}"


def guarded(step):
    """``step`` as a timer callback that ends Blender with exit code 3 on an exception (a failing
    session would otherwise leave the UI running until the runner's timeout)."""

    def tick():
        try:
            return step()
        except Exception:
            traceback.print_exc()
            sys.stdout.flush()
            os._exit(3)

    return tick
