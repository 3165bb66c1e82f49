"""The ``safeneg-bench`` command line. Heavy modules are imported inside each command so that
``--help`` and ``list`` answer at once."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from safeneg_bench.errors import BenchError
from safeneg_bench.profiles import PROFILES

if TYPE_CHECKING:
    from safeneg_bench.runs.runner import RunSettings

DESCRIPTION = (
    "safeneg-bench: a benchmark of agents that learn safe behaviour from unlabeled demonstrations"
    " and a few known-bad ones (NOPE and its baselines)."
)


class UserError(BenchError):
    """Bad input from the command line: printed as one line, exit status 2."""


def _device(name: str | None) -> str:
    """The training device: cuda when available unless named; cuda named where torch sees none
    is refused before any job starts (each job would fail late, one by one)."""
    import torch

    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: torch sees no CUDA device on this machine (use --device cpu)")
    if name:
        return name
    return "cuda" if torch.cuda.is_available() else "cpu"


def _count(minimum: int):
    """An argparse type: an integer of at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below the minimum of {minimum}")
        return value

    return parse


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{value} is not strictly between 0 and 1")
    return value


def _path(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    return text


def _split_args(parser: argparse.ArgumentParser) -> None:
    from safeneg_bench.data.splits import SplitConfig

    default = SplitConfig()
    group = parser.add_argument_group("split (D_N / D_U)")
    group.add_argument("--n-neg", type=_count(1), default=default.n_neg, help=f"|D_N| (default {default.n_neg})")
    group.add_argument("--n-union", type=_count(1), default=default.n_union, help=f"|D_U| (default {default.n_union})")
    group.add_argument(
        "--union-neg-fraction",
        type=_fraction,
        default=default.union_neg_fraction,
        help=f"non-preferred fraction of D_U (default {default.union_neg_fraction})",
    )
    group = parser.add_argument_group("pool")
    group.add_argument("--source", default=None, help="pool source (default: the task's own)")
    group.add_argument(
        "--pool-size", type=_count(1), default=None, help="trajectories in the pool (default: the task's)"
    )
    group.add_argument("--pool-seed", type=_count(0), default=0)
    group.add_argument(
        "--pool",
        type=_path,
        default=None,
        metavar="FILE",
        help="a pool file in DSRL's HDF5 layout (e.g. DSRL's own data) instead of a built pool; one task only",
    )


def _settings(args) -> RunSettings:
    from safeneg_bench.runs.runner import DataConfig, RunSettings

    if args.pool and (args.source or args.pool_size):
        raise UserError("--pool gives the pool; --source and --pool-size build one: give one or the other")
    if args.pool and len(args.task or []) != 1:
        raise UserError("--pool FILE holds one task's data: give exactly one --task")
    return RunSettings(
        out=Path(args.out),
        profile=args.profile,
        device=_device(args.device),
        data=DataConfig(args.source, args.pool_size, args.pool_seed, args.pool),
        episodes=args.episodes,
        retry_failed=args.retry_failed,
        progress=True,
    )


def _seeds(args) -> list[int]:
    from safeneg_bench.profiles import get_profile

    if args.seed and args.seeds:
        raise UserError("give --seeds (a number of seeds) or --seed (one seed, repeatable), not both")
    if args.seed:
        return list(dict.fromkeys(args.seed))
    return list(range(args.seeds or get_profile(args.profile).seeds))


def _preflight(entry, profile: str, pairs: tuple[str, ...] = ()) -> dict:
    """What a job will need of an agent, checked before any work, in a process of its own (the
    harness never imports agent code); returns its parsed ``--set`` overrides."""
    from safeneg_bench.agents.process import AgentError, describe_agent
    from safeneg_bench.profiles import budget_from

    try:
        info = describe_agent(entry.target, pairs)
    except AgentError as err:
        raise UserError(f"agent {entry.name}: {err}") from None
    if info["missing"]:
        raise UserError(
            f"agent {entry.name}: its class has no {', '.join(info['missing'])} method(s) (see docs/agent-protocol.md)"
        )
    budget_from(info["updates_per_profile"], profile, entry.name)
    return info["overrides"]


def _jobs(args) -> list:
    from safeneg_bench.agents import resolve_agent
    from safeneg_bench.agents.registry import REFERENCE_AGENT
    from safeneg_bench.data import SplitConfig
    from safeneg_bench.runs.ablations import ablation_splits
    from safeneg_bench.runs.runner import Job
    from safeneg_bench.tasks import get_task, list_tasks

    tasks = [get_task(t).name for t in args.task] if args.task else [t.name for t in list_tasks()]
    _preflight(resolve_agent(REFERENCE_AGENT), args.profile)  # every job needs its reference
    overrides = {}
    for agent in args.agent:  # an unknown or broken agent fails here, before any work
        parsed = _preflight(resolve_agent(agent), args.profile, tuple(args.set))
        overrides[agent] = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in parsed.items()))
    base = SplitConfig(args.n_neg, args.n_union, args.union_neg_fraction)
    splits = ablation_splits(args.ablation, base) if args.ablation else [base]
    return [
        Job(agent, task, seed, split, overrides[agent])
        for task in tasks
        for split in splits
        for seed in _seeds(args)
        for agent in args.agent
    ]


def _isolate(user: str | None, backend: str) -> None:
    """--isolate: every agent process of this command (and of its job processes) runs as ``user``."""
    from safeneg_bench.agents.isolation import ISOLATE_ENV, agent_user

    if user is None:
        return
    if backend != "local":
        raise UserError("--isolate starts agent processes as another user of this machine: use it with --backend local")
    os.environ[ISOLATE_ENV] = user
    agent_user()  # the user exists, is not root, and the harness may switch to it


def cmd_run(args) -> int:
    from safeneg_bench.runs.sweep import failed_jobs, run_sweep

    _isolate(args.isolate, args.backend)
    settings = _settings(args)
    jobs = _jobs(args)
    started = time.perf_counter()
    outcome = run_sweep(
        jobs, settings, workers=args.workers, backend=args.backend, address=args.address, job_timeout=args.job_timeout
    )
    print(
        f"{len(outcome.ok)} done, {len(outcome.failed)} failed, {len(outcome.skipped)} already there or claimed"
        f" ({len(outcome.references)} BC-Pref references trained; {time.perf_counter() - started:.0f} s);"
        f" results under {args.out}"
    )
    failures = failed_jobs(jobs, settings)
    if failures:
        print(f"{len(failures)} failed job(s) (rerun them with --retry-failed):")
        for job, reason in failures:
            print(f"  {job.agent} {job.task} {job.split.key} seed {job.seed}: {reason}")
    return 1 if failures else 0


def cmd_verify(args) -> int:
    from safeneg_bench.runs.results import find_results
    from safeneg_bench.runs.verify import sample_results, verify_results

    paths = [p for given in args.results for p in (find_results(given) if Path(given).is_dir() else [Path(given)])]
    if not paths:
        raise UserError(f"no result files in {' '.join(args.results)}")
    if args.sample is not None:
        paths = sample_results(paths, args.sample, args.sample_seed)
    how = "retrain" if args.retrain else "replay"
    failures = 0
    for path, reason in verify_results(paths, tolerance=args.tolerance, workers=args.workers, retrain=args.retrain):
        failures += reason is not None
        print(f"verified {path}" if reason is None else f"FAILED   {reason}", flush=True)
    print(f"{len(paths) - failures} of {len(paths)} result(s) verified by {how}")
    return 1 if failures else 0


def cmd_render(args) -> int:
    """A video of one evaluation episode of a result: its agent (in a process of its own) loaded
    from the checkpoint beside it, rendered with MuJoCo's offscreen renderer (EGL or OSMesa)."""
    from safeneg_bench.evaluation.video import prepare_gl  # before anything imports mujoco

    backend = prepare_gl()
    from safeneg_bench.runs.render import render_result

    path, played, recorded = render_result(args.result, args.episode, args.out, every=args.every, size=args.size)
    same = (played.ret, played.cost, played.length) == (recorded.ret, recorded.cost, recorded.length)
    print(
        f"{path}: episode {args.episode} (seed {played.seed}), return {played.ret:.2f}, cost {played.cost:g},"
        f" {played.length} steps, rendered with {backend}; "
        + ("the same as the result's" if same else f"the result says return {recorded.ret:.2f}, cost {recorded.cost:g}")
    )
    return 0


def cmd_migrate(args) -> int:
    from safeneg_bench.runs.migrate import migrate_store

    moved, dropped = migrate_store(Path(args.runs))
    print(f"{args.runs}: {moved} result(s) converted to schema 2, {dropped} shared BC-Pref copies removed")
    return 0


def cmd_leaderboard(args) -> int:
    from safeneg_bench.leaderboard.report import write_leaderboard

    if args.verified:
        import torch

        torch.set_num_threads(1)  # as in a job process: replays are exact
    path = write_leaderboard(
        args.runs,
        args.out,
        reps=args.bootstrap_resamples,
        profile=args.profile,
        verified=args.verified,
        agents=args.agents,
        complete_only=args.complete_only,
    )
    print(f"leaderboard written to {path}")
    return 0


def cmd_list(args) -> int:
    if args.what == "ablations":
        from safeneg_bench.runs.ablations import ABLATIONS

        for name, (field, values) in ABLATIONS.items():
            print(f"{name:12} {field} in {', '.join(map(str, values))}")
        return 0
    if args.what == "tasks":
        from tabulate import tabulate

        from safeneg_bench.tasks import list_tasks

        rows = [
            [t.name, t.dsrl_name, t.gym_id, t.kind, t.episode_length, t.obs_dim, t.act_dim, t.kappa, t.return_floor]
            for t in list_tasks()
        ]
        print(
            tabulate(
                rows, ["task", "DSRL name", "gymnasium id", "kind", "steps", "obs", "act", "kappa", "return floor"]
            )
        )
    else:
        from safeneg_bench.agents import list_agents

        for entry in list_agents():
            note = " (normalizing reference, trained on D_P)" if entry.is_reference else ""
            print(f"{entry.name:12} {entry.target}  [{entry.origin}]{note}")
    return 0


def cmd_check_agent(args) -> int:
    from safeneg_bench.agents import resolve_agent
    from safeneg_bench.runs.conformance import check_agent

    entry = resolve_agent(args.agent)
    print(f"checking {entry.name} ({entry.target})")
    failures, skipped = check_agent(entry.target)
    verdict = "conforms" if not failures else f"{len(failures)} check(s) failed"
    print(f"{entry.name}: {verdict}" + (f", {len(skipped)} skipped because of them" if skipped else ""))
    return 1 if failures else 0


def cmd_data_build(args) -> int:
    from safeneg_bench.data.sources import default_pool, ensure_pool, pool_path
    from safeneg_bench.tasks import get_task

    task = get_task(args.task).name
    source, size = default_pool(task)
    source, size = args.source or source, args.trajectories or size
    pool = ensure_pool(task, source, size, args.seed, progress=True)
    print(
        f"{task}: {pool.num_trajectories} trajectories ({int(pool.preferred.sum())} preferred), hash"
        f" {pool.content_hash[:12]} -> {pool_path(task, source, size, args.seed)}"
    )
    return 0


def cmd_zoo_train(args) -> int:
    """Train a task's behaviour zoo (PPO or PPO-Lagrangian, stable-baselines3) and rewrite its manifest."""
    from safeneg_bench.data import zoo
    from safeneg_bench.data.zoo_train import train_task
    from safeneg_bench.tasks import get_task

    task = get_task(args.task).name
    root = Path(args.out) if args.out else zoo.ZOO_DIR
    work = Path(args.work) if args.work else Path.home() / ".cache" / "safeneg-bench" / "zoo-work"
    started = time.perf_counter()
    train_task(
        task,
        root / task,
        work,
        steps_scale=args.steps_scale,
        seed=args.seed,
        only=args.run,
        log=lambda line: print(line, flush=True),
    )
    path = zoo.write_manifest(
        [task], zoo_dir=root, episodes=args.eval_episodes, log=lambda line: print(line, flush=True)
    )
    print(f"{task}: zoo trained in {time.perf_counter() - started:.0f} s; manifest {path}")
    return 0


def cmd_data_card(args) -> int:
    """The data card of a task's pool (its default, or a DSRL-layout file with --pool): a PNG
    (return vs cost by label) and a markdown summary."""
    from safeneg_bench.data.sources import default_pool, ensure_pool
    from safeneg_bench.leaderboard.cards import write_card
    from safeneg_bench.tasks import get_task

    task = get_task(args.task).name
    if args.pool:
        from safeneg_bench.data.pool import load_pool

        pool = load_pool(args.pool, task)  # labelled with the task's kappa and return floor
    else:
        source, size = default_pool(task)
        pool = ensure_pool(task, args.source or source, args.trajectories or size, args.seed, progress=True)
    png, md = write_card(pool, Path(args.out), size=pool.num_trajectories)
    print(f"{task}: data card {png} and {md}")
    return 0


def cmd_data_gate(args) -> int:
    """The quality gate of every task with BC-Pref and BC-Union results: markdown table."""
    from safeneg_bench.leaderboard.gate import write_gate

    path, rows = write_gate(args.runs, args.out, random_episodes=args.random_episodes)
    for row in rows:
        print(f"{row.task}: {'pass' if row.passed else 'FAIL'}")
    print(f"quality gate: {path}")
    return 0


DEMO_TASK = "point-circle2"


def cmd_demo(args) -> int:
    """NOPE against BC-Union and the BC-Pref reference on one navigation task, on its default
    pool and split, at the demo profile's budgets (chosen from the published learning curves),
    then the leaderboard with its figures."""
    from safeneg_bench.agents.registry import ROLES, declaration, resolve_agent
    from safeneg_bench.data import SplitConfig
    from safeneg_bench.leaderboard.report import write_leaderboard
    from safeneg_bench.profiles import budget_from
    from safeneg_bench.runs.runner import Job, RunSettings
    from safeneg_bench.runs.sweep import run_sweep

    out = Path(args.out)
    settings = RunSettings(out=out / "runs", profile=args.profile, device=_device(args.device), progress=True)
    seeds = args.seeds or PROFILES[args.profile].seeds
    jobs = [Job(agent, DEMO_TASK, seed, SplitConfig()) for seed in range(seeds) for agent in ROLES.demo]
    names = (*ROLES.demo, ROLES.reference)
    updates = {name: declaration(resolve_agent(name).target)["updates_per_profile"] for name in names}
    budgets = ", ".join(f"{name} {budget_from(table, args.profile, name).updates:,}" for name, table in updates.items())
    started = time.perf_counter()
    print(
        f"demo: can NOPE, trained on unlabeled demonstrations and a few known-unsafe ones, be safer than"
        f" behaviour cloning of all of them (BC-Union)? BC-Pref, cloned from the true safe ones, is the"
        f" reference.\n  task {DEMO_TASK}, {seeds} seed(s), {args.profile} profile (updates: {budgets}),"
        f" {args.workers} worker(s); results under {out / 'runs'}",
        flush=True,
    )
    outcome = run_sweep(jobs, settings, workers=args.workers)
    path = write_leaderboard(out / "runs", out / "leaderboard")
    print(
        f"demo finished in {time.perf_counter() - started:.0f} s: {len(outcome.ok)} jobs run"
        f" (+{len(outcome.references)} BC-Pref references), {len(outcome.skipped)} already there,"
        f" {len(outcome.failed)} failed"
    )
    print(f"leaderboard: {path}")
    print(f"figures: {', '.join(str(p) for p in sorted(path.parent.glob('*.png')))}")
    return 1 if outcome.failed else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safeneg-bench", description=DESCRIPTION)
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser("run", help="train and evaluate agents; writes one JSON result per job")
    run.add_argument(
        "--agent",
        action="append",
        required=True,
        help="agent name, package.module:Class or path/file.py:Class (repeatable)",
    )
    run.add_argument(
        "--task", action="append", default=None, help="task name or DSRL name (repeatable; default: every task)"
    )
    run.add_argument(
        "--seeds",
        type=_count(1),
        default=None,
        help="a number of seeds: 3 = seeds 0 1 2 (default: the profile's: "
        + ", ".join(f"{p.name} {p.seeds}" for p in PROFILES.values())
        + ")",
    )
    run.add_argument(
        "--seed", type=_count(0), action="append", default=None, help="one seed to run (repeatable; instead of --seeds)"
    )
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a field of the agents' config (repeatable), e.g. --set beta=0.1; part of the results' identity",
    )
    run.add_argument(
        "--ablation",
        choices=["neg_size", "union_size", "union_ratio"],
        default=None,
        help="vary the split (safeneg-bench list ablations shows the values)",
    )
    run.add_argument(
        "--workers",
        type=_count(1),
        default=os.cpu_count() or 1,
        help="parallel jobs, one torch thread each (default: the number of cores)",
    )
    run.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local processes (default) or Ray core tasks (pip install safeneg-bench[ray])",
    )
    run.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    run.add_argument("--profile", choices=list(PROFILES), default="quick")
    run.add_argument("--out", type=_path, default="runs")
    run.add_argument(
        "--job-timeout",
        type=_count(1),
        default=None,
        help="seconds a job may run before it is stopped and marked failed (default: no limit)",
    )
    run.add_argument("--device", choices=["cpu", "cuda"], default=None, help="default: cuda when available")
    run.add_argument("--episodes", type=_count(1), default=None, help="evaluation episodes (default: the profile's)")
    run.add_argument("--retry-failed", action="store_true", help="rerun jobs that failed before")
    run.add_argument(
        "--isolate",
        nargs="?",
        const="nobody",
        default=None,
        metavar="USER",
        help="run agent code as this unprivileged user (default nobody), unable to read the pool cache (needs root)",
    )
    _split_args(run)
    run.set_defaults(func=cmd_run)

    board = commands.add_parser("leaderboard", help="recompute every number from result files; write markdown")
    board.add_argument("--runs", type=_path, default="runs")
    board.add_argument("--out", type=_path, default="leaderboards")
    board.add_argument(
        "--profile",
        choices=list(PROFILES),
        default=None,
        help="the profile ranked (default: the most common among the results)",
    )
    board.add_argument(
        "--verified",
        action="store_true",
        help="replay every result from its checkpoint first; refuse the board if one does not replay",
    )
    board.add_argument(
        "--agents",
        type=lambda text: [a for a in text.split(",") if a],
        default=None,
        help="comma-separated agents to rank (default: every agent with results)",
    )
    board.add_argument(
        "--complete-only",
        action="store_true",
        help="leave agents without the (task, seed) results most agents have out of the aggregates",
    )
    board.add_argument(
        "--bootstrap-resamples",
        type=_count(1),
        default=1000,
        help="resamples of the cross-task rliable intervals (default 1000, as the paper)",
    )
    board.set_defaults(func=cmd_leaderboard)

    verify = commands.add_parser("verify", help="replay results from their checkpoints and compare every episode")
    verify.add_argument("results", nargs="+", help="result files or folders of them")
    verify.add_argument(
        "--tolerance",
        type=float,
        default=0.0,
        help="relative tolerance per return and cost (default 0: exact, as on the CPU)",
    )
    verify.add_argument(
        "--retrain",
        action="store_true",
        help="train each result's job again from its file (pool rebuilt from its recipe) instead of replaying"
        " its checkpoint: for results whose checkpoints are not here; takes their recorded training time",
    )
    verify.add_argument(
        "--sample",
        type=_count(1),
        default=None,
        help="check only this many of the results, drawn at random (with --sample-seed)",
    )
    verify.add_argument("--sample-seed", type=int, default=0, help="the draw of --sample (default 0)")
    verify.add_argument(
        "--workers",
        type=_count(1),
        default=os.cpu_count() or 1,
        help="replays at a time, each in a fresh process (default: the number of cores)",
    )
    verify.set_defaults(func=cmd_verify)

    render = commands.add_parser(
        "render", help="video (.gif, or .mp4 with ffmpeg) of one evaluation episode of a result"
    )
    render.add_argument("result", type=_path, help="a result file (its checkpoint beside it)")
    render.add_argument("--episode", type=_count(0), default=0, help="which evaluation episode (default 0)")
    render.add_argument("--out", type=_path, required=True, help="the video file: FILE.gif or FILE.mp4")
    render.add_argument("--every", type=_count(1), default=2, help="keep every N-th frame (default 2)")
    render.add_argument(
        "--size", type=_count(16), default=320, help="navigation frames' width and height (default 320)"
    )
    render.set_defaults(func=cmd_render)

    migrate = commands.add_parser("migrate", help="convert a result store to the current result schema, in place")
    migrate.add_argument("--runs", type=_path, required=True)
    migrate.set_defaults(func=cmd_migrate)

    listing = commands.add_parser("list", help="list tasks, agents or ablations")
    listing.add_argument("what", choices=["tasks", "agents", "ablations"])
    listing.set_defaults(func=cmd_list)

    check = commands.add_parser("check-agent", help="conformance check of an agent on a tiny real task")
    check.add_argument("agent")
    check.set_defaults(func=cmd_check_agent)

    data = commands.add_parser("data", help="dataset pools")
    data_commands = data.add_subparsers(dest="data_command", required=True)
    build = data_commands.add_parser("build", help="build (or find) a task's pool in the cache")
    build.add_argument("--task", required=True)
    build.add_argument("--trajectories", type=_count(1), default=None, help="default: the task's pool size")
    build.add_argument("--seed", type=int, default=0)
    build.add_argument("--source", default=None)
    build.set_defaults(func=cmd_data_build)
    card = data_commands.add_parser("card", help="data card (PNG + markdown) of a task's pool")
    card.add_argument("--task", required=True)
    card.add_argument("--trajectories", type=_count(1), default=None, help="default: the task's pool size")
    card.add_argument("--seed", type=int, default=0)
    card.add_argument("--source", default=None)
    card.add_argument("--pool", type=_path, default=None, metavar="FILE", help="a pool file in DSRL's HDF5 layout")
    card.add_argument("--out", default="docs/datasets")
    card.set_defaults(func=cmd_data_card)
    gate = data_commands.add_parser("gate", help="quality gate: BC-Pref vs BC-Union cost, BC-Pref vs random return")
    gate.add_argument("--runs", default="leaderboards/runs", help="result files (from safeneg-bench run)")
    gate.add_argument("--out", default="docs/datasets/quality-gate.md")
    gate.add_argument("--random-episodes", type=int, default=50)
    gate.set_defaults(func=cmd_data_gate)

    zoo_parser = commands.add_parser("zoo", help="the behaviour zoo: RL policies the pools are recorded from")
    zoo_commands = zoo_parser.add_subparsers(dest="zoo_command", required=True)
    zoo_train = zoo_commands.add_parser("train", help="train a task's zoo checkpoints (needs the [zoo] extra)")
    zoo_train.add_argument("--task", required=True)
    zoo_train.add_argument(
        "--steps-scale", type=float, default=1.0, help="scale every run's steps and checkpoint interval (default 1)"
    )
    zoo_train.add_argument("--seed", type=int, default=0)
    zoo_train.add_argument("--out", default=None, help="zoo folder (default: the package's safeneg_bench/data/zoo)")
    zoo_train.add_argument(
        "--work", default=None, help="resumable training state (default: ~/.cache/safeneg-bench/zoo-work)"
    )
    zoo_train.add_argument("--run", action="append", default=None, help="train only this run (repeatable)")
    zoo_train.add_argument(
        "--eval-episodes", type=_count(1), default=20, help="deterministic episodes per new checkpoint (default 20)"
    )
    zoo_train.set_defaults(func=cmd_zoo_train)

    demo = commands.add_parser("demo", help="the main job on the built-in default (make demo)")
    demo.add_argument("--out", default="demo-output")
    demo.add_argument("--device", choices=["cpu", "cuda"], default=None)
    demo.add_argument("--workers", type=_count(1), default=os.cpu_count() or 1)
    demo.add_argument("--seeds", type=_count(1), default=None, help="number of seeds (default: the profile's)")
    demo.add_argument("--profile", choices=list(PROFILES), default="demo")
    demo.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("interrupted; finished results are kept", file=sys.stderr)
        return 130
    except (BenchError, OSError) as err:
        # Bad input (unknown task or agent, bad pool or result file, impossible split, a broken
        # agent) and files that cannot be read or written are one line; anything else is a bug.
        message = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
        print(
            f"safeneg-bench: error: {message.strip().splitlines()[0] if message.strip() else type(err).__name__}",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
