"""How much memory this machine can give a process now (no bpy, no third-party packages).

The upsampling budget (``solver.upsample.Upsampler``) follows it instead of a fixed figure, so a
level that fits a 64 GB workstation is refused up front on an 8 GB laptop rather than swapping.

Sources, in order: Linux ``/proc/meminfo`` ``MemAvailable`` (free plus reclaimable page cache,
what the kernel would hand out without swapping), a cgroup memory limit when it is lower
(containers, SLURM jobs), Windows ``GlobalMemoryStatusEx.ullAvailPhys`` (ctypes), and POSIX
``sysconf`` (``SC_AVPHYS_PAGES``, macOS/BSD: free pages only, so an underestimate).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["available_memory", "upsample_budget", "BUDGET_FRACTION", "FALLBACK_BYTES"]

#: share of the available memory a bake may plan to use (the rest: Blender, the OS, other jobs)
BUDGET_FRACTION = 0.8
#: used when no source answers (an unknown platform): the old fixed budget
FALLBACK_BYTES = 8 * 1024**3


def _meminfo_available(path: str = "/proc/meminfo") -> int | None:
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("MemAvailable:"):
            parts = line.split()
            try:
                return int(parts[1]) * 1024  # kB
            except (IndexError, ValueError):
                return None
    return None


def _cgroup_limit() -> int | None:
    """The remaining room under a cgroup v2 / v1 memory limit, or None when unlimited."""
    for limit_file, usage_file in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),
    ):
        try:
            raw = Path(limit_file).read_text().strip()
            if raw == "max":
                return None
            limit = int(raw)
            usage = int(Path(usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit >= 1 << 60:  # v1 reports "unlimited" as a huge number
            return None
        return max(limit - usage, 0)
    return None


def _windows_available() -> int | None:
    import ctypes

    class MemoryStatusEx(ctypes.Structure):
        _fields_ = [
            ("dwLength", ctypes.c_ulong), ("dwMemoryLoad", ctypes.c_ulong),
            ("ullTotalPhys", ctypes.c_ulonglong), ("ullAvailPhys", ctypes.c_ulonglong),
            ("ullTotalPageFile", ctypes.c_ulonglong), ("ullAvailPageFile", ctypes.c_ulonglong),
            ("ullTotalVirtual", ctypes.c_ulonglong), ("ullAvailVirtual", ctypes.c_ulonglong),
            ("ullAvailExtendedVirtual", ctypes.c_ulonglong),
        ]

    st = MemoryStatusEx()
    st.dwLength = ctypes.sizeof(MemoryStatusEx)
    if not ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(st)):  # type: ignore[attr-defined]
        return None
    return int(st.ullAvailPhys)


def _sysconf_available() -> int | None:
    try:
        pages = os.sysconf("SC_AVPHYS_PAGES")
        size = os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None
    return int(pages) * int(size) if pages > 0 and size > 0 else None


def available_memory() -> int | None:
    """Bytes this process could allocate now without swapping, or None when unknown."""
    if sys.platform.startswith("linux"):
        avail = _meminfo_available()
        room = _cgroup_limit()
        if avail is not None and room is not None:
            return min(avail, room)
        if avail is not None or room is not None:
            return avail if avail is not None else room
    if sys.platform == "win32":
        try:
            return _windows_available()
        except (OSError, AttributeError):
            return None
    return _sysconf_available()


def upsample_budget() -> int:
    """The default upsampling memory budget in bytes: :data:`BUDGET_FRACTION` of
    :func:`available_memory` (:data:`FALLBACK_BYTES` when that is unknown)."""
    avail = available_memory()
    return FALLBACK_BYTES if avail is None else int(BUDGET_FRACTION * avail)
