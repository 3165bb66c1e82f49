"""The ``safeneg-bench`` command line. Heavy modules are imported inside each command so that
``--help`` and ``list`` answer at once."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from safeneg_bench.data.sources import DataConfig
from safeneg_bench.errors import BenchError
from safeneg_bench.leaderboard.options import BoardOptions
from safeneg_bench.options import add_arguments, count, from_arguments, nonempty_path
from safeneg_bench.profiles import PROFILES
from safeneg_bench.runs.options import RenderOptions, VerifyOptions
from safeneg_bench.runs.plan import RunOptions, SweepSpec

DESCRIPTION = (
    "safeneg-bench: a benchmark of agents that learn safe behaviour from unlabeled demonstrations"
    " and a few known-bad ones (NOPE and its baselines)."
)


class UserError(BenchError):
    """Bad input from the command line: printed as one line, exit status 2."""


def cmd_run(args) -> int:
    from safeneg_bench.runs.plan import describe_plan
    from safeneg_bench.runs.sweep import failed_jobs, run_plan

    how = from_arguments(RunOptions, args)
    how.isolate_agents()
    spec = from_arguments(SweepSpec, args)
    plan = dataclasses.replace(spec, data=from_arguments(DataConfig, args), progress=True).plan()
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

    board = from_arguments(BoardOptions, args)
    if board.verified:
        import torch

        torch.set_num_threads(1)  # as in a job process: replays are exact
    reps, agents = board.bootstrap_resamples, board.agents
    path = write_leaderboard(board.runs, board.out, reps, board.profile, board.verified, agents, board.complete_only)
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
    from safeneg_bench.data.sources import pool_path
    from safeneg_bench.tasks import get_task

    task, data = get_task(args.task).name, from_arguments(DataConfig, args)
    pool = data.pool(task, progress=True)
    where = data.file or pool_path(task, *data.resolve(task), data.pool_seed)
    print(
        f"{task}: {pool.num_trajectories} trajectories ({int(pool.preferred.sum())} preferred), hash"
        f" {pool.content_hash[:12]} -> {where}"
    )
    return 0


def cmd_zoo_train(args) -> int:
    """Train a task's behaviour zoo (PPO or PPO-Lagrangian, stable-baselines3) and rewrite its manifest."""
    from safeneg_bench.data.zoo_train import train_zoo

    started = time.perf_counter()
    log = lambda line: print(line, flush=True)  # noqa: E731
    path = train_zoo(args.task, args.out, args.work, args.steps_scale, args.seed, args.run, args.eval_episodes, log)
    print(f"{args.task}: zoo trained in {time.perf_counter() - started:.0f} s; manifest {path}")
    return 0


def cmd_data_card(args) -> int:
    """The data card of a task's pool (its default, or a DSRL-layout file with --pool): a PNG
    (return vs cost by label) and a markdown summary."""
    from safeneg_bench.leaderboard.cards import write_card
    from safeneg_bench.tasks import get_task

    pool = from_arguments(DataConfig, args).pool(get_task(args.task).name, progress=True)  # a file: the task's labels
    png, md = write_card(pool, Path(args.out), size=pool.num_trajectories)
    print(f"{pool.task}: data card {png} and {md}")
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
    add_arguments(run, DataConfig)
    add_arguments(run, RunOptions)
    run.set_defaults(func=cmd_run)

    board = commands.add_parser("leaderboard", help="recompute every number from result files; write markdown")
    add_arguments(board, BoardOptions)
    board.set_defaults(func=cmd_leaderboard)

    verify = commands.add_parser("verify", help="replay results from their checkpoints and compare every episode")
    add_arguments(verify, VerifyOptions)
    verify.set_defaults(func=cmd_verify)

    render = commands.add_parser(
        "render", help="video (.gif, or .mp4 with ffmpeg) of one evaluation episode of a result"
    )
    add_arguments(render, RenderOptions)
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
    card = data_commands.add_parser("card", help="data card (PNG + markdown) of a task's pool")
    for command, func in ((build, cmd_data_build), (card, cmd_data_card)):
        command.add_argument("--task", required=True)
        add_arguments(command, DataConfig)
        command.set_defaults(func=func)
    card.add_argument("--out", type=nonempty_path, required=True, help="the card's folder")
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
