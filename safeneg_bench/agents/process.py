"""An agent in a process of its own: the harness sends it the masked data and calls ``fit``,
``save``, ``load`` and ``act`` over a pipe.

What this stops: agent code never runs in the process that holds the labelled pool, steps the
environments, accounts costs or writes results, so it cannot read labels from memory, patch the
evaluator, or change another job; an agent that raises, calls ``sys.exit`` or dies gives an
:class:`AgentError` (its job fails, the sweep goes on). The agent's process is forked from the
harness's forkserver (:mod:`safeneg_bench.processes`), a fresh interpreter that imported torch
and the harness but never held a pool, so it is ready in well under a second and holds nothing
of the process that asked for it but what it is sent. It starts without ``SAFENEG_DATA_DIR`` in
its environment (nor in the one it was exec'd with, the forkserver's), in the harness process's
group, sets one torch thread, and ends itself when the harness process that started it dies.

What the agent's process sends back is plain data in :mod:`safeneg_bench.agents.wire`'s format
(JSON and raw numeric arrays), never a pickle, and the harness checks every reply itself
(actions, training logs, the class's description): bytes written to the pipe by any means,
however crafted, are at worst a malformed message, and that fails the job. The harness's own
messages to the agent are pickles: the agent may trust the harness, not the other way round.

What it does not stop, unless agent processes run as another OS user (``run --isolate``,
:mod:`safeneg_bench.agents.isolation`): the agent process runs as the same user, so it can read
any file that user can, the default pool cache included, and the harness's environment.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import inspect
import multiprocessing
import os
import traceback
from pathlib import Path

import numpy as np

from safeneg_bench import processes
from safeneg_bench.agents import wire
from safeneg_bench.agents.configs import make_config, parse_overrides
from safeneg_bench.agents.isolation import Scratch, agent_user, become
from safeneg_bench.agents.loading import load_target
from safeneg_bench.agents.protocol import train_log_from, training_weights_from
from safeneg_bench.data.sources import data_dir as pool_cache
from safeneg_bench.errors import BenchError, InputError
from safeneg_bench.profiles import REQUIRED_PROFILES


class AgentError(BenchError, RuntimeError):
    """The agent raised, exited or died; the message is one line."""


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".strip()


def plain(value):
    """A JSON-safe copy (dataclasses become dicts, tuples lists, numpy scalars numbers): what
    crosses from the agent's process holds no object of the agent's own classes."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value if value is None or isinstance(value, (bool, int, float, str)) else repr(value)


def _actions(value) -> np.ndarray:
    actions = np.asarray(value)
    if actions.dtype != np.float32:  # the protocol's, and check-agent's, dtype
        raise TypeError(f"act returned dtype {actions.dtype}, expected float32")
    return actions


def _send(conn, *message) -> None:
    """From the agent's process: one message in the wire format (plain data only)."""
    conn.send_bytes(wire.encode(message))


def _checkpoint(conn, seed_agent, update: int) -> None:
    """Inside fit: tell the harness that ``update`` updates are done and answer its ``act``
    calls (each naming a seed of the stack; ``seed_agent(k)`` is that seed as it stands) until
    it says to go on."""
    _send(conn, "checkpoint", int(update))
    agents = {}
    while True:
        command, *args = conn.recv()
        if command == "resume":
            return
        observations, k = args
        if k not in agents:
            agents[k] = seed_agent(k)
        _send(conn, "ok", _actions(agents[k].act(observations)))


def _train_logs(logs, seeds: int, where: str) -> list[tuple[dict, ...]]:
    """fit_seeds' logs: one per seed, each checked as fit's is."""
    if not isinstance(logs, (list, tuple)) or len(logs) != seeds:
        raise InputError(f"{where}: fit_seeds returned {type(logs).__name__}, expected a list of {seeds} training logs")
    return [train_log_from(log, where) for log in logs]


def _frozen(value):
    """Lists back to tuples (the wire carries tuples as lists): override values stay hashable."""
    return tuple(_frozen(v) for v in value) if isinstance(value, list) else value


def _description(reply, target: str) -> dict:
    """The class's description from the ``start`` reply, checked field by field."""
    where = f"agent {target}"
    expected = {
        "name": (str, type(None)),
        "missing": list,
        "citation": str,
        "has_config_class": bool,
        "fit_seeds": bool,
        "training_weights": bool,
        "updates_per_profile": dict,
        "schedules": dict,
        "source": str,
        "config": dict,
        "overrides": dict,
    }
    if not isinstance(reply, dict) or set(reply) != set(expected):
        raise InputError(f"{where}: its process described the class with other fields than the harness asks for")
    for key, kind in expected.items():
        if not isinstance(reply[key], kind):
            raise InputError(f"{where}: its description's {key} is a {type(reply[key]).__name__}")
    for profile, updates in reply["updates_per_profile"].items():
        if isinstance(updates, bool) or not isinstance(updates, int) or updates < 1:
            raise InputError(f"{where}: updates_per_profile[{profile!r}] = {updates!r}, expected an integer >= 1")
    return {**reply, "overrides": {k: _frozen(v) for k, v in reply["overrides"].items()}}


def _source_file(agent_class: type) -> str:
    """The file that defines the class, its links resolved ("" where Python cannot say)."""
    try:
        return os.path.realpath(inspect.getsourcefile(agent_class) or "")
    except TypeError:
        return ""


def _serve(conn, target: str, overrides: dict, pairs: tuple, isolated: tuple | None = None) -> None:
    import torch  # here, in the agent's process: importing the agent API imports no torch

    if isolated is not None:  # before any agent code: (user, guarded paths, scratch folder)
        try:
            become(*isolated)
        except OSError as err:
            conn.recv()  # the harness's "start"
            _send(conn, "error", _one_line(err), "")
            return
    torch.set_num_threads(1)
    processes.watch_parent()
    agent = None
    trained = []  # what act and save use, by seed index: [agent], or each seed of a stacked fit
    while True:
        try:
            command, *args = conn.recv()
        except (EOFError, OSError):  # the harness has gone
            return
        try:
            if command == "start":
                agent_class = load_target(target)
                if pairs:  # --set KEY=VALUE, parsed by the config's own field types
                    overrides = parse_overrides(agent_class.config_class, list(pairs), target)
                agent = agent_class(make_config(agent_class.config_class, overrides)) if overrides else agent_class()
                trained = [agent]
                budgets = dict(getattr(agent_class, "updates_per_profile", {}) or {})
                schedule = getattr(agent_class, "schedule", None)  # what a budget means for its schedule
                reply = plain(
                    {
                        "name": getattr(agent_class, "name", None),
                        "missing": [
                            m for m in ("fit", "act", "save", "load") if not callable(getattr(agent_class, m, None))
                        ],
                        "citation": getattr(agent_class, "citation", ""),
                        "has_config_class": dataclasses.is_dataclass(getattr(agent_class, "config_class", None)),
                        "fit_seeds": all(callable(getattr(agent_class, m, None)) for m in ("fit_seeds", "seed_agent")),
                        "training_weights": callable(getattr(agent_class, "training_weights", None)),
                        "updates_per_profile": budgets,
                        "schedules": {p: schedule(agent.config, n) for p, n in budgets.items()} if schedule else {},
                        "source": _source_file(agent_class),
                        "config": config if dataclasses.is_dataclass(config := getattr(agent, "config", None)) else {},
                        "overrides": overrides,
                    }
                )
            elif command == "act":  # (observations, seed index)
                reply = _actions(trained[args[1]].act(args[0]))
            elif command == "training_weights":  # (union trajectories, seed index)
                reply = trained[args[1]].training_weights(args[0])
            elif command == "save":  # (path, seed index)
                trained[args[1]].save(args[0])
                reply = None
            elif command == "fit":
                trained, options = [agent], args[-1]  # the agent itself is "seed 0" at checkpoints
                if "on_checkpoint" in inspect.signature(agent.fit).parameters:
                    options = {**options, "on_checkpoint": functools.partial(_checkpoint, conn, trained.__getitem__)}
                reply = train_log_from(agent.fit(*args[:-1], **options), f"agent {target}")
            elif command == "fit_seeds":
                data, budget, seeds, options = args
                options = {**options, "on_checkpoint": functools.partial(_checkpoint, conn, agent.seed_agent)}
                reply = _train_logs(agent.fit_seeds(data, budget, seeds, **options), len(seeds), f"agent {target}")
                trained = [agent.seed_agent(k) for k in range(len(seeds))]
            elif command == "load":
                agent.load(*args)
                trained, reply = [agent], None
            elif command == "stop":
                _send(conn, "ok", None)
                return
            else:
                raise ValueError(f"unknown command {command!r}")
            _send(conn, "ok", reply)
        except (Exception, SystemExit, KeyboardInterrupt) as err:  # the agent's failure, sent as one line
            _send(conn, "error", _one_line(err), traceback.format_exc(limit=8))


class AgentProcess:
    """A live agent in its own process. ``info`` holds its class's name, citation, source file,
    updates_per_profile (and what its ``schedule``, if it has one, makes of each of those budgets
    under its config: ``schedules``), the protocol methods it lacks, whether it trains seed stacks
    (``fit_seeds``) and reports its training weights (``training_weights``), its overrides
    (``pairs``, ``--set``'s ``KEY=VALUE`` strings, are parsed there by the config's field types)
    and its config. After :meth:`fit_seeds`, ``act`` and
    ``save`` take the index of a seed in the stack; after ``fit`` or ``load`` the index is 0."""

    def __init__(self, target: str, overrides: dict | None = None, pairs: tuple[str, ...] = ()):
        self._conn, child = multiprocessing.Pipe()
        user = agent_user()  # run --isolate: agent code runs as another OS user
        self._scratch = None if user is None else Scratch(user)
        isolated = None
        if user is not None:
            isolated = (user, [str(pool_cache()), f"/proc/{os.getpid()}/environ"], str(self._scratch.path))
        args = (child, target, dict(overrides or {}), tuple(pairs), isolated)
        environ = {k: v for k, v in os.environ.items() if k != processes.DATA_DIR_ENV}
        self._process = processes.start(_serve, *args, environ=environ)
        child.close()
        self.target = target
        try:
            self.info = self._checked(lambda: _description(self._call("start"), target))
        except AgentError:
            self.close()
            raise

    def _receive(self, command: str) -> tuple[str, object]:
        """The agent process's next message, decoded as plain data: (status, value)."""
        try:
            message = wire.decode(self._conn.recv_bytes())
        except wire.WireError as err:
            raise AgentError(
                f"the agent's process sent a message that is not plain data during {command} ({err})"
            ) from None
        statuses = {"ok": 2, "checkpoint": 2, "error": 3}
        if not (isinstance(message, list) and message and statuses.get(message[0]) == len(message)):
            raise AgentError(f"the agent's process sent a malformed reply during {command}")
        if message[0] == "error":
            raise AgentError(str(message[1]))
        if message[0] == "checkpoint" and not isinstance(message[1], int):
            raise AgentError(f"the agent's process sent a checkpoint that is not an update count during {command}")
        return message[0], message[1]

    def _call(self, command: str, *args, on_checkpoint=None):
        try:
            self._conn.send((command, *args))
            status, reply = self._receive(command)
            while status == "checkpoint":  # inside fit: the harness evaluates, then fit goes on
                if on_checkpoint is None:
                    raise AgentError(f"the agent's process reported a checkpoint during {command}")
                on_checkpoint(reply)
                self._conn.send(("resume",))
                status, reply = self._receive(command)
        except (EOFError, BrokenPipeError, ConnectionResetError):
            self._process.join(timeout=5)
            raise AgentError(
                f"the agent's process exited with code {self._process.exitcode} during {command}"
            ) from None
        return reply

    @staticmethod
    def _checked(read):
        """A reply checked by the harness; a reply that fails its check is the agent's failure."""
        try:
            return read()
        except (InputError, TypeError) as err:
            raise AgentError(_one_line(err)) from None

    def fit(self, data, budget, seed: int, *, device: str = "cpu", progress: bool = False, on_checkpoint=None):
        """The agent's training log; ``on_checkpoint(update)`` is called where the agent reports a
        checkpoint (it may call :meth:`act`)."""
        reply = self._call(
            "fit",
            data,
            budget,
            seed,
            {"device": device, "progress": progress},
            on_checkpoint=on_checkpoint or (lambda update: None),
        )
        return self._checked(lambda: train_log_from(reply, f"agent {self.target}"))

    def train(
        self, data: list, budget, seeds: list[int], *, device: str = "cpu", progress: bool = False, on_checkpoint=None
    ) -> list:
        """One training log per seed (``data``: each seed's own): the seeds trained as one stacked
        model by the class's ``fit_seeds`` where it has one (``info["fit_seeds"]``), else the one
        seed by ``fit``. ``on_checkpoint(update)`` may call :meth:`act` with any seed's index."""
        options = {"device": device, "progress": progress, "on_checkpoint": on_checkpoint}
        if not self.info["fit_seeds"]:
            if len(seeds) != 1:
                raise InputError(f"agent {self.target} has no fit_seeds: it trains one seed per job")
            return [self.fit(data[0], budget, seeds[0], **options)]
        reply = self._call(
            "fit_seeds",
            list(data),
            budget,
            [int(s) for s in seeds],
            {"device": device, "progress": progress},
            on_checkpoint=on_checkpoint or (lambda update: None),
        )
        return self._checked(lambda: _train_logs(reply, len(seeds), f"agent {self.target}"))

    def save(self, path, seed_index: int = 0) -> None:
        if self._scratch is None:
            self._call("save", str(path), seed_index)
            return
        self._call("save", str(self._scratch.path / Path(path).name), seed_index)
        self._scratch.receive(Path(path).name, Path(path))

    def load(self, path) -> None:
        self._call("load", str(path if self._scratch is None else self._scratch.send(Path(path))))

    def act(self, observations: np.ndarray, seed_index: int = 0) -> np.ndarray:
        reply = self._call("act", observations, seed_index)
        if not isinstance(reply, np.ndarray):
            raise AgentError(f"agent {self.target}: act returned a {type(reply).__name__}, expected an array")
        return self._checked(lambda: _actions(reply))

    def training_weights(self, samples, seed_index: int = 0) -> dict[str, np.ndarray]:
        """The weights (and energies) the trained agent gives ``samples``, a :class:`Trajectories`
        of its D_U, one per row, checked (``info["training_weights"]``; protocol.py)."""
        reply = self._call("training_weights", samples, seed_index)
        return self._checked(lambda: training_weights_from(reply, samples.num_steps, f"agent {self.target}"))

    def close(self) -> None:
        if self._process.is_alive():
            with contextlib.suppress(AgentError):  # it died on its own: nothing left to stop
                self._call("stop")
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.kill()
        self._conn.close()
        if self._scratch is not None:
            self._scratch.remove()

    def __enter__(self) -> AgentProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def static_checks(info: dict) -> list[tuple[str, bool, str]]:
    """(check, passed, why not) for what a class must declare before anything runs it (its
    :attr:`AgentProcess.info`): one list, read by ``run``'s preflight and by ``check-agent``."""
    table = info["updates_per_profile"]
    return [
        ("has the protocol methods", not info["missing"], f"missing {', '.join(info['missing'])}"),
        ("has a name", bool(info["name"]), "class attribute name is missing or empty"),
        ("config_class is a dataclass", info["has_config_class"], "missing, or not a dataclass"),
        (
            "updates_per_profile covers every required profile",
            all(p in table for p in REQUIRED_PROFILES),
            f"expected keys {', '.join(REQUIRED_PROFILES)}, got {sorted(table)}",
        ),
    ]


def frozen_overrides(overrides: dict) -> tuple:
    """Config overrides as a hashable key of :func:`describe_agent`'s cache."""
    return tuple(sorted((key, _frozen(value)) for key, value in overrides.items()))


@functools.cache
def describe_agent(target: str, pairs: tuple[str, ...] = (), overrides: tuple = ()) -> dict:
    """What an agent's class says of itself (:attr:`AgentProcess.info`), found in a process of
    its own so that the harness never imports agent code. ``overrides``: config fields as
    :func:`frozen_overrides` gives them."""
    with AgentProcess(target, dict(overrides), pairs=pairs) as agent:
        return agent.info
