"""Signals as errors (``pipeline/guards.py``): deferred and immediate blocks, nesting (a signal seen
by an outer block stops the inner one, also across two copies of the module), exit codes."""

from __future__ import annotations

import os
import signal
import time

import pytest
from _bake_helpers import bare_module


@pytest.fixture(scope="module")
def guards():
    return bare_module("pipeline.guards")


def test_a_deferred_block_raises_at_its_next_check(guards):
    errors = bare_module("pipeline.errors")
    with pytest.raises(errors.Interrupted, match="the bake was interrupted by SIGTERM: stopped its workers") as exc:
        with guards.interruptible("bake", deferred=True) as intr:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
            assert intr.signal == "SIGTERM"  # recorded, not raised
            intr.check()
    assert exc.value.signum == signal.SIGTERM and errors.exit_code(exc.value) == 143
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the previous handler is back


def test_an_immediate_block_raises_where_the_main_thread_is(guards):
    errors = bare_module("pipeline.errors")
    with pytest.raises(errors.Interrupted, match="interrupted by SIGINT"):
        with guards.interruptible("solve"):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
            pytest.fail("not interrupted")


def test_a_signal_of_the_outer_block_stops_an_inner_one_of_another_copy(guards, extension):
    """The command line's outer block (its bare tree) and a save's inner block (the extension's
    copy of the module): a signal before the save begins stops it before it writes anything."""
    from complex_wrinkle_fields.pipeline import guards as installed
    from complex_wrinkle_fields.pipeline.errors import Interrupted

    with guards.interruptible("command", deferred=True, final_check=False) as outer:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        with pytest.raises(Interrupted, match="the save of x.blend was interrupted by SIGINT: the previous file"):
            with installed.interruptible("save of x.blend", deferred=True, outcome="the previous file is unchanged"):
                pytest.fail("the save began after the signal")
        assert outer.signal == "SIGINT"
    assert not outer.signal  # forgotten once the outermost block ended
