"""How harness processes start (safeneg_bench.processes): forked from a forkserver, each as a
spawned one started, with its creator's environment and process group, no labelled pool in
memory, no pool cache in an agent's environment, and ending when its creator dies."""

import json
import multiprocessing
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

from helpers import MISBEHAVING, alive
from safeneg_bench import processes
from safeneg_bench.agents.process import AgentError, AgentProcess
from safeneg_bench.agents.registry import BUILTIN_AGENTS
from safeneg_bench.profiles import Budget


def _parent_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def _report(conn) -> None:
    with open("/proc/self/environ", "rb") as f:
        started_with = f.read()
    conn.send({"environ": dict(os.environ), "started_with": started_with, "group": os.getpgrp()})


def test_the_forkserver_preloads_every_built_in_agents_module():
    assert {target.partition(":")[0] for target in BUILTIN_AGENTS.values()} <= set(processes.PRELOAD)


def test_a_child_has_its_creators_environment_and_group_but_was_started_without_the_cache(monkeypatch):
    processes.context()  # the forkserver runs: what is set now, it never saw
    monkeypatch.setenv("SAFENEG_TEST_LATE", "set after the forkserver started")
    ours, theirs = multiprocessing.Pipe()
    child = processes.start(_report, theirs)
    report = ours.recv()
    child.join()
    assert report["environ"]["SAFENEG_TEST_LATE"] == "set after the forkserver started"
    assert report["environ"]["SAFENEG_DATA_DIR"] == os.environ["SAFENEG_DATA_DIR"]  # a job process reads the cache
    assert b"SAFENEG_DATA_DIR=" not in report["started_with"]  # /proc/<pid>/environ does not name it
    assert report["group"] == os.getpgrp()


def test_an_agents_process_holds_no_pool_and_not_the_caches_location(tiny_pool, tiny_data):
    # This process holds a labelled pool, and SAFENEG_DATA_DIR names the cache (conftest).
    assert tiny_pool.preferred.any() and os.environ["SAFENEG_DATA_DIR"]
    with AgentProcess(f"{MISBEHAVING}:Snoops") as agent:
        agent.fit(tiny_data, Budget("smoke", 1), seed=0)  # Snoops raises where it finds either


def _like_a_job_process(conn, pool, data) -> None:
    """With a labelled pool in memory (``pool``, as a job process holds one), fits Snoops; sends
    None, or what Snoops found."""
    with AgentProcess(f"{MISBEHAVING}:Snoops") as agent:
        try:
            agent.fit(data, Budget("smoke", 1), seed=0)
            conn.send(None)
        except AgentError as err:
            conn.send(str(err))


def test_an_agent_started_by_a_job_process_holding_a_pool_finds_none(tiny_pool, tiny_data):
    ours, theirs = multiprocessing.Pipe()
    job = processes.start(_like_a_job_process, theirs, tiny_pool, tiny_data)
    assert ours.recv() is None
    job.join()
    assert job.exitcode == 0


def test_an_agents_process_computes_with_one_torch_thread(tmp_path, tiny_data):
    # A forkserver started where OMP_NUM_THREADS asks for two: the agent's process still sets one.
    data = tmp_path / "data.pkl"
    data.write_bytes(pickle.dumps(tiny_data))
    script = (
        "import json, pickle, sys\n"
        "from safeneg_bench.agents.process import AgentError, AgentProcess\n"
        "from safeneg_bench.profiles import Budget\n"
        "if __name__ == '__main__':\n"
        f"    with AgentProcess({str(MISBEHAVING)!r} + ':ReportsItsThreads') as agent:\n"
        f"        log = agent.fit(pickle.loads(open({str(data)!r}, 'rb').read()), Budget('smoke', 1), 0)\n"
        "    print(json.dumps(log))\n"
    )
    (tmp_path / "threads.py").write_text(script)
    env = {**os.environ, "OMP_NUM_THREADS": "2", "PYTHONPATH": os.pathsep.join(sys.path)}
    done = subprocess.run([sys.executable, str(tmp_path / "threads.py")], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == [{"update": 0, "torch_threads": 1.0}]


def _sleep_watching(conn) -> None:
    processes.watch_parent()
    conn.send((os.getpid(), os.getpgrp()))
    time.sleep(600)


def _start_a_sleeper(conn) -> None:
    os.setpgrp()  # a group of its own, as a job process makes
    processes.start(_sleep_watching, conn)
    time.sleep(600)


def test_a_forked_child_starts_its_own_from_the_same_forkserver_and_ends_with_its_creator():
    ours, theirs = multiprocessing.Pipe()
    creator = processes.start(_start_a_sleeper, theirs)
    sleeper, group = ours.recv()
    try:
        assert _parent_of(sleeper) == _parent_of(creator.pid)  # the forkserver, which outlives the creator
        assert group == creator.pid  # in its creator's group: killing the group kills it
        os.kill(creator.pid, signal.SIGKILL)
        creator.join()
        deadline = time.monotonic() + 10
        while alive(sleeper) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive(sleeper), "a child outlived the process that started it"
    finally:
        for pid in (creator.pid, sleeper):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
