"""Running this process on one core with one XLA thread, and at a lower priority (`ombrl run --core/--nice`).

Two one-core jobs side by side on a 2-core machine do not oversubscribe it: each is bound to its core and
XLA runs its programs on one thread there (its default pool has a thread per core of the machine).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ombrl.errors import ConfigError

ONE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
"""XLA_FLAGS of one XLA thread (those the benchmarks and the one-core drivers measured)."""


def _threads() -> list[int]:
    """This process's threads: Linux keeps a thread's affinity and nice value per thread, so a change made
    for the pid alone leaves the threads already started (e.g. a BLAS pool) as they were; the ones started
    later inherit their starter's."""
    tasks = Path("/proc/self/task")
    return sorted(int(t.name) for t in tasks.iterdir()) if tasks.is_dir() else [0]


def _bind(core: int) -> None:
    """Bind every thread of this process to `core`."""
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, {core})
        except ProcessLookupError:  # a thread that ended meanwhile
            pass


def pin_to_core(core: int, argv: list[str]) -> None:
    """Bind this process to core `core` with one XLA thread. XLA reads XLA_FLAGS once, when JAX starts its
    backend, which an imported module may already have done: so when they are not set yet the process is
    started again in its place (`argv`: its arguments after the program, e.g. ["run", "x.toml", "--core",
    "1"]) with them set, bound to the core from its start. Returns only in a process that runs pinned."""
    allowed = os.sched_getaffinity(0)
    if core not in allowed:
        cores = ", ".join(map(str, sorted(allowed)))
        raise ConfigError(f"--core {core}: this process may run on core(s) {cores}", "pick one of them")
    _bind(core)
    flags = os.environ.get("XLA_FLAGS", "")
    if ONE_THREAD_XLA not in flags:
        env = {**os.environ, "XLA_FLAGS": f"{flags} {ONE_THREAD_XLA}".strip()}
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, [sys.executable, "-m", "ombrl.cli", *argv], env)


def lower_priority(increment: int) -> None:
    """Raise the niceness of every thread of this process by `increment` (as `nice -n` does for a command;
    the threads and processes it starts later inherit it)."""
    if increment < 0:
        raise ConfigError(f"--nice {increment}: a process can only lower its own priority",
                          "give --nice 0 or more (10 is `nice`'s default)")
    if not increment:
        return
    for tid in _threads():
        try:
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment))
        except ProcessLookupError:
            pass
