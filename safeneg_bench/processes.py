"""How the harness starts the processes it runs code in (job processes, agents' processes,
replays, pool recorders), and how they end with the process that started them.

Every one is forked from a forkserver: a Python process that imported torch, numpy, MuJoCo,
gymnasium and the harness once (:data:`PRELOAD`), so that a child is ready in a fraction of a
second where a spawned one imported them again (4-7 s on the project's loaded 2-core machine). A
child starts as a spawned one did in everything the harness relies on:

- From a clean state. The forkserver is a fresh interpreter (started by exec, never a fork of the
  process that asks for it), so it never held a pool; it imports modules only, none of which
  loads data; and it runs no torch operation, so no thread pool is forked half-made (each child
  sets its own torch threads).
- With its creator's environment, not the forkserver's: :func:`start` sends the environment along
  (an agent's lacks ``SAFENEG_DATA_DIR``) and the child takes it on before anything else. The
  forkserver is started without ``SAFENEG_DATA_DIR`` (as is a process :func:`start` spawns), so
  not even the environment a child was exec'd with (``/proc/<pid>/environ``, the forkserver's)
  names the pool cache.
- In its creator's process group, as a spawned child is: a job's agent dies with its job's group,
  and Ctrl-C reaches what it reached.
- Ending when its creator dies (:func:`watch_parent`), although its OS parent is the forkserver.

A process the forkserver forked starts its own children from the same forkserver
(multiprocessing would start a second one, importing torch again). ``SAFENEG_START_METHOD=spawn``
starts every process as before, each importing what it needs (to compare:
``benchmarks/test_bench_startup.py``). This module imports nothing heavy, so every layer may use it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import forkserver, resource_tracker

DATA_DIR_ENV = "SAFENEG_DATA_DIR"  # where the labelled pools are cached; never an agent's to know
METHOD_ENV = "SAFENEG_START_METHOD"
# Imported by the forkserver: heavy libraries and the harness code that job processes, agents'
# processes and replays run; none of it loads data or runs torch at import. Only the forkserver
# imports them, by name: this module is below every layer and imports none of them. The built-in
# agents' modules are the registry's (tests/test_processes.py checks that each is listed); an
# agent given by path or module is imported in its own process only.
PRELOAD = [
    "numpy",
    "torch",
    "mujoco",
    "gymnasium",
    "safeneg_bench.runs.backends",
    "safeneg_bench.runs.verify",
    "safeneg_bench.agents.configs",
    "safeneg_bench.tasks.navigation",
    "safeneg_bench.tasks.velocity",
    "safeneg_bench.algorithms.bc",
    "safeneg_bench.algorithms.dwbc",
    "safeneg_bench.algorithms.ipl",
    "safeneg_bench.algorithms.nope",
    "safeneg_bench.algorithms.safedice",
]


def context() -> multiprocessing.context.BaseContext:
    """The context every harness process is started from: forkserver (its server running), or
    spawn where ``SAFENEG_START_METHOD`` says so."""
    method = os.environ.get(METHOD_ENV, "forkserver")
    if method not in ("forkserver", "spawn"):
        raise ValueError(f"{METHOD_ENV}={method!r}: expected forkserver or spawn")
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        server = forkserver._forkserver
        if server.get_inherited_fds() is not None and not hasattr(server, "_forkserver_authkey"):
            # Forked by the forkserver: its address and "alive" pipe are inherited, and asking
            # it for a child is all there is to do (multiprocessing would start a server of
            # this process's own). Python 3.14's forkserver wants a key its children lack:
            # there, such a process starts a server of its own.
            server.ensure_running = resource_tracker.ensure_running
        ctx.set_forkserver_preload(PRELOAD)
        with _without_data_dir():
            server.ensure_running()
    return ctx


_environ_lock = threading.Lock()  # two threads starting processes would restore each other's pop


@contextlib.contextmanager
def _without_data_dir():
    """``SAFENEG_DATA_DIR`` out of this process's environment for a moment: what is exec'd
    meanwhile (a spawned child, the forkserver) does not inherit it."""
    with _environ_lock:
        data_dir = os.environ.pop(DATA_DIR_ENV, None)
        try:
            yield
        finally:
            if data_dir is not None:
                os.environ[DATA_DIR_ENV] = data_dir


def start(target, *args, environ: dict[str, str] | None = None) -> multiprocessing.process.BaseProcess:
    """A started process that runs ``target(*args)`` with this process's environment, or
    ``environ``, in this process's group."""
    environ = dict(os.environ) if environ is None else environ
    process = context().Process(target=_child, args=(environ, os.getpgrp(), target, args))
    with _without_data_dir():
        process.start()
    return process


def executor(workers: int, initializer=None, **kwargs) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes, each started as :func:`start` starts one; ``initializer``
    runs first in each."""
    initargs = (dict(os.environ), os.getpgrp(), initializer, ())
    return ProcessPoolExecutor(workers, mp_context=context(), initializer=_child, initargs=initargs, **kwargs)


def _child(environ: dict[str, str], group: int, target, args: tuple) -> None:
    """In the new process, first: its creator's environment and process group, then ``target``."""
    os.environ.clear()
    os.environ.update(environ)
    os.setpgid(0, group)
    if target is not None:
        target(*args)


def watch_parent() -> None:
    """End this process as soon as the process that started it dies, however it died (a SIGKILL
    runs none of its clean-up, and an orphan would go on using a core). A process that
    multiprocessing started watches its creator (its OS parent may be the forkserver, which
    outlives it); any other (a Ray worker) checks its OS parent every second."""
    creator = multiprocessing.parent_process()
    parent = os.getppid()

    def watch() -> None:
        if creator is not None:
            creator.join()  # its end of a pipe to this process closes when it dies
        else:
            while os.getppid() == parent:
                time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
