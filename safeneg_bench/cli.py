"""The ``safeneg-bench`` command line. Heavy modules are imported inside each command so that
``--help`` and ``list`` answer at once."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from safeneg_bench.errors import BenchError
from safeneg_bench.profiles import PROFILES
from safeneg_bench.runs.plan import RunOptions, SweepSpec, add_arguments, count, from_arguments, nonempty_path

DESCRIPTION = (
    "safeneg-bench: a benchmark of agents that learn safe behaviour from unlabeled demonstrations"
    " and a few known-bad ones (NOPE and its baselines)."
)


class UserError(BenchError):
    """Bad input from the command line: printed as one line, exit status 2."""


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
    from safeneg_bench.runs.plan import describe_plan
    from safeneg_bench.runs.sweep import failed_jobs, run_plan

    how = from_arguments(RunOptions, args)
    _isolate(how.isolate, how.backend)
    plan = dataclasses.replace(from_arguments(SweepSpec, args), progress=True).plan()
    if how.dry_run:
        print("\n".join(describe_plan(plan, how.workers)))
        return 0
    started = time.perf_counter()
    outcome = run_plan(plan, workers=how.workers, backend=how.backend, address=how.address, job_timeout=how.job_timeout)
    print(
        f"{len(outcome.ok)} done, {len(outcome.failed)} failed, {len(outcome.skipped)} already there or claimed"
        f" ({len(outcome.references)} BC-Pref references trained; {time.perf_counter() - started:.0f} s);"
        f" results under {args.out}"
    )
    failures = failed_jobs(plan)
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
    from safeneg_bench.agents.registry import ROLES
    from safeneg_bench.leaderboard.report import write_leaderboard
    from safeneg_bench.runs.sweep import run_plan

    out = Path(args.out)
    spec = SweepSpec(
        ROLES.demo,
        (DEMO_TASK,),
        args.seeds,
        profile=args.profile,
        out=str(out / "runs"),
        device=args.device,
        progress=True,
    )
    plan = spec.plan()
    updates = {p.job.entry.name: p.updates for p in sorted(plan.jobs, key=lambda p: not p.requested)}
    budgets = ", ".join(f"{name} {count:,}" for name, count in updates.items())
    started = time.perf_counter()
    print(
        f"demo: can NOPE, trained on unlabeled demonstrations and a few known-unsafe ones, be safer than"
        f" behaviour cloning of all of them (BC-Union)? BC-Pref, cloned from the true safe ones, is the"
        f" reference.\n  task {DEMO_TASK}, {len(spec.seed_list())} seed(s), {args.profile} profile (updates:"
        f" {budgets}), {args.workers} worker(s); results under {out / 'runs'}",
        flush=True,
    )
    outcome = run_plan(plan, workers=args.workers)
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
    add_arguments(run, SweepSpec)
    add_arguments(run, RunOptions)
    run.set_defaults(func=cmd_run)

    board = commands.add_parser("leaderboard", help="recompute every number from result files; write markdown")
    board.add_argument("--runs", type=nonempty_path, default="runs")
    board.add_argument("--out", type=nonempty_path, default="leaderboards")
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
        type=count(1),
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
        type=count(1),
        default=None,
        help="check only this many of the results, drawn at random (with --sample-seed)",
    )
    verify.add_argument("--sample-seed", type=int, default=0, help="the draw of --sample (default 0)")
    verify.add_argument(
        "--workers",
        type=count(1),
        default=os.cpu_count() or 1,
        help="replays at a time, each in a fresh process (default: the number of cores)",
    )
    verify.set_defaults(func=cmd_verify)

    render = commands.add_parser(
        "render", help="video (.gif, or .mp4 with ffmpeg) of one evaluation episode of a result"
    )
    render.add_argument("result", type=nonempty_path, help="a result file (its checkpoint beside it)")
    render.add_argument("--episode", type=count(0), default=0, help="which evaluation episode (default 0)")
    render.add_argument("--out", type=nonempty_path, required=True, help="the video file: FILE.gif or FILE.mp4")
    render.add_argument("--every", type=count(1), default=2, help="keep every N-th frame (default 2)")
    render.add_argument("--size", type=count(16), default=320, help="navigation frames' width and height (default 320)")
    render.set_defaults(func=cmd_render)

    migrate = commands.add_parser("migrate", help="convert a result store to the current result schema, in place")
    migrate.add_argument("--runs", type=nonempty_path, required=True)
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
    build.add_argument("--trajectories", type=count(1), default=None, help="default: the task's pool size")
    build.add_argument("--seed", type=int, default=0)
    build.add_argument("--source", default=None)
    build.set_defaults(func=cmd_data_build)
    card = data_commands.add_parser("card", help="data card (PNG + markdown) of a task's pool")
    card.add_argument("--task", required=True)
    card.add_argument("--trajectories", type=count(1), default=None, help="default: the task's pool size")
    card.add_argument("--seed", type=int, default=0)
    card.add_argument("--source", default=None)
    card.add_argument(
        "--pool", type=nonempty_path, default=None, metavar="FILE", help="a pool file in DSRL's HDF5 layout"
    )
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
        "--eval-episodes", type=count(1), default=20, help="deterministic episodes per new checkpoint (default 20)"
    )
    zoo_train.set_defaults(func=cmd_zoo_train)

    demo = commands.add_parser("demo", help="the main job on the built-in default (make demo)")
    demo.add_argument("--out", default="demo-output")
    demo.add_argument("--device", choices=["cpu", "cuda"], default=None)
    demo.add_argument("--workers", type=count(1), default=os.cpu_count() or 1)
    demo.add_argument("--seeds", type=count(1), default=None, help="number of seeds (default: the profile's)")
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
