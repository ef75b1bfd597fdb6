"""Dask as the distributed engine: keyframe-pair solves and bake chunks on a cluster's workers.

The cluster is the user's (``dask scheduler`` + ``dask worker`` by hand, ``dask-jobqueue`` on
SLURM/PBS, ``dask-kubernetes``, a ``LocalCluster``); this module only submits tasks and gathers
them, so the scheduling, retries and worker management are Dask's.

Workers need Python with numpy, scipy, libigl and ``dask[distributed]``, not Blender and not
this extension: :func:`ship_code` zips the bpy-free ``solver/`` and ``pipeline/`` folders as a
package ``cwf_farm_<hash>`` and uploads it with ``Client.upload_file`` (Dask re-installs it on
workers that join or restart later).  A task is ``cwf_remote(package, module, function, args)``,
a small function pickled *by value* (it is defined here from source, outside any importable
module), which imports the function on the worker and returns its result or its error as plain
data, so no exception class of the shipped package has to exist on the client.

A worker lost mid-task (killed, out of memory, its machine gone) costs only that task: the
scheduler re-runs it elsewhere (up to ``distributed.scheduler.allowed-failures`` times, then
``KilledWorker``, reported as :class:`~.errors.WorkerLostError`).  Bake chunks write their frames
at fixed places in a shared staging cache, so a re-run writes the same bytes.  A cluster with no
worker (none started yet, or all gone for good) would keep the tasks waiting for ever: after
``worker_wait`` seconds (``pipeline.settings``, default 60) without a worker, :func:`run_tasks`
stops with a :class:`~.errors.WorkerLostError`, logging how long it has waited every few seconds.
A task's bug comes back with its traceback, logged at ERROR and carried by the raised error.

``dask``/``distributed`` are imported only when a cluster is used: the extension works without
them.  No bpy.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import pickle
import re
import tempfile
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import settings
from .errors import BakeError, CWFError, SettingError, WorkerLostError

log = logging.getLogger(__name__)

__all__ = ["connect", "ship_code", "run_tasks", "TaskStats", "PIP_LINE", "WorkerLostError"]

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ("solver", "pipeline")
#: what a TD installs on the workers (the versions this project tests with)
PIP_LINE = ("pip install numpy==1.26.4 scipy==1.16.3 libigl==2.6.3 dask==2026.8.0 distributed==2026.8.0"
            " OpenEXR==3.5.3 pypng==0.20220715.0")  # the last two write wrinkle maps (a MAPS bake)
#: ``scheme://host[:port]``: the host a name or an address (IPv6 in brackets), the port digits
_SCHEDULER = re.compile(r"^(tcp|tls|ws|wss|inproc|ucx)://(\[[0-9A-Fa-f:.]+\]|[^\s/:\[\]]+)(?::(\d{1,5}))?/?$")
#: seconds between two looks at a cluster's tasks and workers; between two "waiting" lines
_POLL, _SAY_EVERY = 0.1, 10.0

_REMOTE_SRC = '''
def cwf_remote(package, module, func, args):
    """Run ``package.module.func(*args)`` on a Dask worker; the result or the error as data."""
    import importlib
    import traceback

    try:
        mod = importlib.import_module(package + "." + module)
        return {"ok": getattr(mod, func)(*args)}
    except Exception as exc:  # returned whole, not raised: its class lives in the shipped package
        user = importlib.import_module(package + ".pipeline.errors").is_user_error(exc)
        return {"error": type(exc).__name__, "message": str(exc), "user": user, "traceback": traceback.format_exc()}
'''
_ns: dict[str, Any] = {"__name__": "cwf_remote_by_value"}  # not in sys.modules: cloudpickle sends it by value
exec(compile(_REMOTE_SRC, "<cwf_remote>", "exec"), _ns)
cwf_remote = _ns["cwf_remote"]

_SHIPPED: dict[int, str] = {}


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise SettingError(
            "a Dask scheduler was given, but Dask is not installed in this Python (it is not bundled with "
            f"the extension): {PIP_LINE}"
        ) from None
    return distributed


def connect(scheduler: str | Any, timeout: float = 30.0) -> Any:
    """A ``distributed.Client`` for ``scheduler``: an address ``tcp://HOST:PORT`` (also tls://,
    ws://, ucx://), or a ``Client``/cluster object, returned as given (a cluster gets a Client)."""
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        return scheduler
    if not isinstance(scheduler, str):
        return distributed.Client(scheduler)
    m = _SCHEDULER.match(scheduler.strip())
    if not m or (m[3] is not None and not 1 <= int(m[3]) <= 65535):
        raise SettingError(f"scheduler {scheduler!r} is not a Dask scheduler address: use tcp://HOST:PORT "
                           "(PORT a number in 1..65535, e.g. tcp://10.0.0.5:8786)")
    try:
        return distributed.Client(scheduler.strip(), timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise SettingError(f"cannot reach the Dask scheduler at {scheduler} within {timeout:.0f} s: {exc}") from exc


def _code_zip() -> tuple[str, bytes]:
    """``(package name, zip bytes)`` of the bpy-free folders; the name carries their hash, so a
    worker that already holds another version of the code never mixes the two."""
    files = sorted(p for d in SHIPPED for p in (ROOT / d).rglob("*.py") if "__pycache__" not in p.parts)
    h = hashlib.sha256()
    for p in files:
        h.update(str(p.relative_to(ROOT)).encode())
        h.update(p.read_bytes())
    package = f"cwf_farm_{h.hexdigest()[:12]}"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(f"{package}/__init__.py", '"""CWF solver and pipeline, shipped to Dask workers."""\n')
        for p in files:
            zf.write(p, f"{package}/{p.relative_to(ROOT).as_posix()}")
    return package, buf.getvalue()


def ship_code(client: Any) -> str:
    """Upload the bpy-free code to every worker of ``client`` (once per client); its package name."""
    if id(client) in _SHIPPED:
        return _SHIPPED[id(client)]
    package, data = _code_zip()
    with tempfile.TemporaryDirectory(prefix="cwf_ship_") as tmp:
        path = os.path.join(tmp, f"{package}.zip")
        with open(path, "wb") as fh:
            fh.write(data)
        client.upload_file(path, load=True)
    _SHIPPED[id(client)] = package
    return package


@dataclass
class TaskStats:
    """What a run moved between the client and the workers (pickled task arguments and results)."""

    tasks: int = 0
    sent_bytes: int = 0
    received_bytes: int = 0


def run_tasks(
    client: Any,
    module: str,
    func: str,
    arg_lists: Sequence[tuple],
    *,
    what: str = "task",
    on_result: Callable[[int, Any], None] | None = None,
    stats: TaskStats | None = None,
    error: type[CWFError] = BakeError,
    worker_wait: float | None = None,
    cancel: Callable[[], bool] | None = None,
) -> list[Any]:
    """Run ``pipeline.<module>.<func>(*args)`` (``module`` relative to the shipped package, e.g.
    ``'pipeline.chunks'``) for every ``args`` on the cluster; the results in input order.

    ``on_result(i, result)`` is called as each task finishes (progress).  The first task that
    fails cancels the rest and raises ``error`` with its message (a user error) or a
    ``RuntimeError`` carrying the worker's traceback (a bug, also logged at ERROR); a task that
    lost its workers ``allowed-failures`` times raises :class:`WorkerLostError`, and so does a
    cluster without any worker for ``worker_wait`` seconds (default: the setting).  ``cancel()``
    is asked while waiting (it may raise, e.g. ``guards.Interrupt.check``; True stops with
    :class:`WorkerLostError`): the tasks still pending are cancelled on any exit.
    """
    distributed = _distributed()
    worker_wait = float(settings.check("worker_wait", settings.default("worker_wait") if worker_wait is None else worker_wait))
    package = ship_code(client)
    futures = [
        client.submit(cwf_remote, package, module, func, tuple(args), pure=False, key=f"cwf-{what}-{i}-{os.urandom(4).hex()}")
        for i, args in enumerate(arg_lists)
    ]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(futures)
    if stats is not None:
        stats.tasks += len(futures)
        stats.sent_bytes += sum(len(pickle.dumps(tuple(a))) for a in arg_lists)
    watch = _WorkerWatch(client, what, worker_wait)

    def waiting() -> None:  # between two looks at the tasks: no worker for too long, or cancelled
        watch.check()
        if cancel is not None and cancel():
            raise WorkerLostError(f"the {what}s on the Dask cluster were cancelled")

    try:
        pending = distributed.as_completed(futures)
        while not pending.is_empty():
            batch = pending.next_batch(block=False)
            if not batch:
                waiting()
                time.sleep(_POLL)
                continue
            for fut in batch:
                i = index[fut.key]
                out = _outcome(distributed, fut, f"{what} {i + 1} of {len(futures)}", error, waiting)
                results[i] = out
                if stats is not None:
                    stats.received_bytes += len(pickle.dumps({"ok": out}))
                if on_result is not None:
                    on_result(i, out)
    finally:
        pending_futures = [f for f in futures if not f.done()]
        if pending_futures:
            client.cancel(pending_futures)
        for f in futures:
            f.release()
    return results


def _outcome(distributed: Any, fut: Any, which: str, error: type[CWFError], waiting: Callable[[], None]) -> Any:
    """The result of a finished task ``fut`` (``which``: ``'bake chunk 2 of 9'``), or its error.
    A result held by a worker that died meanwhile is computed again (Dask reschedules it): while
    it is not there, ``waiting()`` is called every :data:`_POLL` seconds (it raises to stop)."""
    try:
        while True:
            try:
                out = fut.result(timeout=_POLL)
                break
            except TimeoutError:  # (distributed.TimeoutError is this one)
                waiting()
    except distributed.KilledWorker as exc:
        raise WorkerLostError(f"{which} lost its Dask worker too many times ({exc}): stopped") from exc
    except distributed.client.FutureCancelledError as exc:
        raise WorkerLostError(f"{which} was cancelled by the cluster: {exc}") from exc
    if "error" in out:
        if out["user"]:
            raise error(f"{which} failed on a worker: {out['message']}")
        tb = out["traceback"].rstrip()
        log.error("%s failed on a Dask worker with %s: %s\n%s", which, out["error"], out["message"], tb)
        bug = RuntimeError(f"{which} failed on a worker with {out['error']}: {out['message']}")
        bug.add_note(f"raised on the Dask worker:\n{tb}")
        raise bug
    return out["ok"]


class _WorkerWatch:
    """Whether the cluster has had no worker for longer than ``wait`` seconds (then
    :class:`WorkerLostError`); says how long it has waited every :data:`_SAY_EVERY` seconds (a
    quarter of ``wait`` if that is shorter)."""

    def __init__(self, client: Any, what: str, wait: float) -> None:
        self.client, self.what, self.wait = client, what, wait
        self.since: float | None = None
        self.said = 0.0
        self.looked = 0.0

    def check(self) -> None:
        now = time.monotonic()
        if now - self.looked < min(1.0, self.wait / 8):  # one scheduler round trip a second at most
            return
        self.looked = now
        if self.client.scheduler_info().get("workers"):
            self.since = None
            return
        if self.since is None:
            self.since, self.said = now, now
        waited = now - self.since
        address = getattr(getattr(self.client, "scheduler", None), "address", "the scheduler")
        if waited >= self.wait:
            raise WorkerLostError(
                f"no Dask worker is connected to {address} (waited {waited:.0f} s, Worker Wait is {self.wait:g} s): "
                f"the {self.what}s were not run; start workers (dask worker {address}) and run it again"
            )
        if now - self.said >= min(_SAY_EVERY, self.wait / 4):
            self.said = now
            log.info("waiting for a Dask worker at %s: %.0f of %g s", address, waited, self.wait)
