"""What the command lines share (``pipeline/command_line.py``), without bpy: frame ranges with
negative frames, one log format and three levels, one error rule with its exit codes."""

from __future__ import annotations

import argparse
import io
import logging
import os
import signal

import pytest
from _bake_helpers import bare_module


@pytest.fixture(scope="module")
def cl():
    return bare_module("pipeline.command_line")


@pytest.mark.parametrize(("text", "frames"), [
    ("1-200", (1, 200)), ("-10-20", (-10, 20)), ("-5--1", (-5, -1)), ("3:3", (3, 3)), (" -7 .. -2 ", (-7, -2)),
    ("5", (5, 5)), ("-4", (-4, -4)),  # one frame
])
def test_frame_ranges_parse_with_negative_frames(cl, text, frames):
    assert cl.frame_range(text) == frames


@pytest.mark.parametrize("text", ["20-3", "1-", "a-b", "1.5-3", "-1--5"])
def test_bad_frame_ranges_are_refused(cl, text):
    with pytest.raises(argparse.ArgumentTypeError, match="frame range must look like 1-200"):
        cl.frame_range(text)


def test_a_negative_range_after_its_option_is_glued_to_it(cl):
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=cl.frame_range)
    p.add_argument("--render-frames", type=cl.frame_range)
    p.add_argument("--level", type=int)
    for argv, want in ((["--frames", "-10-20"], (-10, 20)), (["--frames=-10-20"], (-10, 20)),
                       (["--frames", "-5--1"], (-5, -1)), (["--frames", "-5"], (-5, -5))):
        assert p.parse_args(cl.glue_values(argv, ("--frames", "--render-frames"))).frames == want
    # only frame ranges after the named options: a negative number stays for argparse, others untouched
    assert cl.glue_values(["--level", "-3", "--frames", "-x"], ("--frames",)) == ["--level", "-3", "--frames", "-x"]


def _logged(cl, level: int, name: str) -> tuple[str, str]:
    out, err = io.StringIO(), io.StringIO()
    logger = logging.getLogger(name)
    for h in list(logger.handlers):
        logger.removeHandler(h)
    import sys

    real = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = out, err
    try:
        cl.configure_logging(level, [name])
    finally:
        sys.stdout, sys.stderr = real
    child = logging.getLogger(f"{name}.pipeline.something")  # a module of the package
    child.debug("a detail")
    child.info("baked frame 25/40")
    child.warning("removed a stale file")
    child.error("cannot save /x")
    return out.getvalue(), err.getvalue()


@pytest.mark.parametrize(("argv", "out", "err"), [
    ([], ["cwf: baked frame 25/40"], ["cwf: warning: removed a stale file", "cwf: error: cannot save /x"]),
    (["--verbose"], ["cwf: a detail", "cwf: baked frame 25/40"], ["cwf: warning: removed a stale file",
                                                                   "cwf: error: cannot save /x"]),
    (["--quiet"], [], ["cwf: warning: removed a stale file", "cwf: error: cannot save /x"]),
])
def test_one_format_three_levels(cl, argv, out, err):
    p = argparse.ArgumentParser()
    cl.add_verbosity(p)
    level = cl.log_level(p.parse_args(argv))
    got_out, got_err = _logged(cl, level, f"cwf_test_levels_{len(argv)}_{''.join(argv)}")
    assert got_out.splitlines() == out and got_err.splitlines() == err


def test_verbose_and_quiet_exclude_each_other(cl):
    p = argparse.ArgumentParser()
    cl.add_verbosity(p)
    with pytest.raises(SystemExit):
        p.parse_args(["--verbose", "--quiet"])


def test_run_gives_one_line_and_the_exit_code(cl, caplog):
    errors = bare_module("pipeline.errors")
    log = logging.getLogger("cwf_test_run")

    def refuse():
        raise errors.SettingError("Levels (levels) must be an integer in 0..6, got 7\n  (see the docs)")

    with caplog.at_level("ERROR", logger="cwf_test_run"):
        assert cl.run(refuse, log) == 1
    assert [r.getMessage() for r in caplog.records] == ["Levels (levels) must be an integer in 0..6, got 7 (see the docs)"]
    assert cl.run(lambda: None, log) == 0

    def interrupted():
        os.kill(os.getpid(), signal.SIGTERM)  # taken at the next safe point, as a step's cancel() does
        guards = bare_module("pipeline.guards")
        with guards.interruptible("bake", deferred=True) as intr:
            intr.check()

    assert cl.run(interrupted, log) == 143

    def bug():
        raise KeyError("a bug")

    with pytest.raises(KeyError):  # a bug keeps its traceback
        cl.run(bug, log)
