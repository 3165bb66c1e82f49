"""Isolated agent processes: agent code runs as an unprivileged OS user (``run --isolate``).

An agent's process (:mod:`safeneg_bench.agents.process`) keeps agent code away from the harness's
memory, but as the same OS user it can still read that user's files: the pool cache with its
rewards, costs and labels, and the harness's environment (``/proc/<pid>/environ``), which names
the cache. With ``SAFENEG_ISOLATE_USER`` set (``safeneg-bench run --isolate [USER]``, default
``nobody``), every agent process drops to that user before it imports agent code, and first
checks that it can no longer read the pool cache or the harness's environment; if it can, the
agent never starts and its job fails with the path it could read. Checkpoints travel through a
folder of the agent user's own: the harness moves what ``save`` wrote into the result store
and copies a checkpoint there for ``load``.

This needs the harness to run as root (to start processes as another user) and the agent's
file to be readable by that user. torch and the harness are imported before the switch; a
module that agent code imports later must be readable by the user too (a Python installed in a
private home is not: the job then fails with the import error). What it does not stop:
anything world-readable (other results, the repository), and rebuilding the labels from the
public pool recipe: a pool is a deterministic function of its source, size and ``--pool-seed``,
so an official board keeps its pool seed private until the results are in.
"""

from __future__ import annotations

import os
import pwd
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from safeneg_bench.errors import InputError

ISOLATE_ENV = "SAFENEG_ISOLATE_USER"


@dataclass(frozen=True)
class AgentUser:
    name: str
    uid: int
    gid: int


def agent_user() -> AgentUser | None:
    """The user agent processes run as (``SAFENEG_ISOLATE_USER``), or None: the harness's own."""
    name = os.environ.get(ISOLATE_ENV)
    if not name:
        return None
    try:
        entry = pwd.getpwnam(name)
    except KeyError:
        raise InputError(f"--isolate: no user {name!r} on this machine") from None
    if os.geteuid() != 0:
        raise InputError(f"--isolate: starting agent processes as {name!r} needs the harness to run as root")
    if entry.pw_uid == 0:
        raise InputError(f"--isolate: {name!r} is root; name an unprivileged user")
    return AgentUser(name, entry.pw_uid, entry.pw_gid)


def become(user: AgentUser, guarded: list[str], scratch: str) -> None:
    """In the agent's process, before any agent code: drop to ``user`` for good, then make sure
    no ``guarded`` path can be read."""
    os.setgroups([])
    os.setgid(user.gid)
    os.setuid(user.uid)
    os.environ["HOME"] = scratch  # the harness's home is not the agent's
    os.chdir(scratch)
    for path in guarded:
        try:
            if os.path.isdir(path):
                os.listdir(path)
            else:
                Path(path).read_bytes()
        except OSError:
            continue
        raise PermissionError(f"isolation failed: user {user.name!r} can read {path}")


class Scratch:
    """A folder of the agent user's own, through which checkpoints travel."""

    def __init__(self, user: AgentUser):
        self.path = Path(tempfile.mkdtemp(prefix="safeneg-agent-"))
        os.chown(self.path, user.uid, user.gid)
        self.user = user

    def receive(self, name: str, destination: Path) -> None:
        """Move what the agent saved as ``name`` (and files it named after it) to ``destination``."""
        for file in self.path.glob(f"{name}*"):
            shutil.move(file, destination.with_name(destination.name + file.name[len(name) :]))

    def send(self, source: Path) -> Path:
        """Copy a checkpoint (and files named after it) where the agent can read it."""
        for file in source.parent.glob(f"{source.name}*"):
            target = self.path / file.name
            shutil.copyfile(file, target)
            os.chown(target, self.user.uid, self.user.gid)
        return self.path / source.name

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
