"""``ioda``: the command line of the platform.

Each subcommand imports what it needs when it runs, so ``ioda simulate`` never pays for FastAPI
and ``ioda serve`` never pays for matplotlib. Every expected failure (bad input, a missing or
corrupt artefact) ends with one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

TASKS = ("goal-nav-2d", "plant-watering")
VARIANTS = ("exit-penalty", "return-first", "spill-stop", "upright-only")
"""policies.tasks' shipped tasks and their variants, repeated so --help needs no numpy (IODA_TASKS may add more)."""
CONDITIONS = ("naive", "ioda", "always-project", "ioda-mean", "ioda-follow")
PROJECTIONS = ("raw-l1", "goal-relative")  # policies.bundle.PROJECTIONS, repeated so --help needs no numpy
EXIT_USAGE = 2
SVDD_EPOCHS = 200  # policies.ood.SVDDConfig.epochs; repeated here so --help needs no torch import


class CliError(Exception):
    """An expected failure: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # argparse prints a usage block first; one line naming the problem is what the user needs.
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _emit(result: dict[str, Any], as_json: bool) -> None:
    if as_json:
        from analysis.json_values import to_json

        print(json.dumps(to_json(result), indent=2))
    else:
        for key, value in result.items():
            print(f"{key:>28}: {value:.4g}" if isinstance(value, float) else f"{key:>28}: {value}")


def cmd_train(args: argparse.Namespace) -> None:
    from policies.pipeline import train_policy
    from policies.training import TrainConfig

    info = train_policy(args.variant, TrainConfig(timesteps=args.timesteps, seed=args.seed), progress_bar=True)
    _emit({k: v for k, v in info.items() if not isinstance(v, dict)}, args.json)


def _variants(args: argparse.Namespace) -> list[str]:
    """``--variant`` as given, else every variant of ``--task``, else every trained variant of every task."""
    from policies.artefacts import Manifest
    from policies.tasks import all_variants, task_named

    if args.variant:
        if args.task is not None:
            _belongs(args.task, args.variant)
        return list(args.variant)
    if args.task is not None:
        return list(task_named(args.task).variants)
    manifest = Manifest()
    trained = [v for v in all_variants() if manifest.seeds(v)]
    if not trained:
        raise CliError("no trained policy in the manifest; run `ioda train --variant VARIANT` first")
    return trained


def _belongs(task: str, variants: Sequence[str]) -> None:
    from policies.tasks import task_named

    found = task_named(task)
    for variant in variants:
        if variant not in found.variants:
            raise CliError(f"variant {variant!r} is not a variant of {task}; its variants: {', '.join(found.variants)}")


def cmd_rollouts(args: argparse.Namespace) -> None:
    from policies.evaluate import Seeds, parse_seeds
    from policies.pipeline import record_rollouts

    wanted = parse_seeds(args.policy_seeds) if args.policy_seeds else None
    for variant in _variants(args):
        for n in Seeds().check(variant, wanted):
            info = record_rollouts(variant, episodes=args.episodes, seed=args.seed, policy_seed=n)
            _emit({"variant": variant, **info}, args.json)


def cmd_fit_ood(args: argparse.Namespace) -> None:
    from policies.evaluate import Seeds, parse_seeds
    from policies.ood import SVDDConfig
    from policies.pipeline import fit_ood

    wanted = parse_seeds(args.policy_seeds) if args.policy_seeds else None
    for variant in _variants(args):
        for n in Seeds().check(variant, wanted):
            config = SVDDConfig(epochs=args.epochs, seed=args.seed)
            info = fit_ood(variant, config, quantile=args.quantile, policy_seed=n)
            flat = {k: v for k, v in info.items() if not isinstance(v, dict)}
            _emit({"variant": variant, "policy_seed": n, **flat}, args.json)


def cmd_simulate(args: argparse.Namespace) -> None:
    from policies.bundle import DEFAULT_PROJECTION_NAME
    from policies.evaluate import Run, Seeds, describe, evaluate, parse_seeds
    from policies.tasks import task_of
    from policies.users import UserConfig

    if args.task is not None:
        _belongs(args.task, [args.variant])
    run = Run(args.variant, args.condition, args.projection or DEFAULT_PROJECTION_NAME, args.detector)
    layouts = _layouts(task_of(args.variant), args)
    user = UserConfig(tremor_std=args.tremor, lag_steps=args.lag, seed=args.seed)
    seeds = parse_seeds(args.policy_seeds) if args.policy_seeds else None
    result = evaluate(Seeds(), run, seeds, layouts, user)
    if args.json:
        _emit(result, True)
    else:
        print("\n".join(describe(result)))


def _layouts(task: Any, args: argparse.Namespace) -> Any:
    """The task's novel layouts with the options the user gave (``--beyond`` for goal navigation, ``--pots`` for
    plant watering): an option another task does not have is one line."""
    options = {k: v for k, v in (("beyond", args.beyond), ("pots", args.pots)) if v is not None}
    try:
        return task.novel_layouts(args.episodes, seed=args.seed, **options)
    except TypeError:
        raise CliError(f"{', '.join('--' + k for k in options)} does not apply to the task {task.name}") from None


def cmd_figure(args: argparse.Namespace) -> None:
    from analysis.task_figures import figure_for
    from policies.evaluate import parse_seeds

    seeds = parse_seeds(args.policy_seeds) if args.policy_seeds else None
    out = Path(args.out or f"out/figure-{args.task}")
    summary, lines = figure_for(args.task)(out, episodes=args.episodes, seed=args.seed, policy_seeds=seeds)
    if args.json:
        _emit(summary, True)
        return
    print("\n".join(lines))


def cmd_figure1(args: argparse.Namespace) -> None:
    from analysis.figure1 import describe, figure1
    from policies.evaluate import parse_seeds

    seeds = parse_seeds(args.policy_seeds) if args.policy_seeds else None
    summary = figure1(Path(args.out), episodes=args.episodes, seed=args.seed, policy_seeds=seeds)
    if args.json:
        _emit(summary, True)
        return
    print("\n".join(describe(summary, Path(args.out))))


def cmd_bench(args: argparse.Namespace) -> None:
    from policies.bench import BenchConfig, run_bench
    from policies.bundle import load_bundle
    from policies.tasks import task_named

    if args.task is None:  # the 2-D task's benchmark as it always ran: |D| grown to 100,000 states
        config = BenchConfig(seed=args.seed)
        variant = args.variant or VARIANTS[0]
    else:  # a task's benchmark at its shipped |D|, unless --history-states says otherwise
        config = BenchConfig(seed=args.seed, min_history_states=args.history_states)
        variant = args.variant or task_named(args.task).variants[0]
        _belongs(args.task, [variant])
    _emit(run_bench(load_bundle(variant), config), args.json)


def cmd_serve(args: argparse.Namespace) -> None:
    from server.memory import limit_arenas

    limit_arenas()  # before any serving thread allocates (see server/memory.py)
    from server.app import create_app
    from server.db.engine import make_engine
    from server.headless import SERVED_BY_DEFAULT, study_source
    from server.scene.tasks import renderer_for
    from server.serving import serve
    from server.settings import Settings
    from study.definition import load_study

    settings = Settings(dev=True) if args.dev else Settings()
    try:
        sources = [study_source(s) for s in (args.study or [str(p) for p in SERVED_BY_DEFAULT])]
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from exc
    definitions = [load_study(src) for src in sources]  # validate before anything starts
    for definition in definitions:  # a task the scene cannot draw runs headless only: one line, nothing started
        renderer_for(definition.task)
    slugs = [d.slug for d in definitions]
    make_engine(settings.database_url).dispose()  # an unreachable database: one line here, not a startup traceback
    app = create_app(settings, sources)
    for slug in slugs:
        print(f"participant link: {settings.public_url}/join/{slug}")
    print(f"admin API:        {settings.public_url}/docs  (header 'Authorization: Bearer <ADMIN_TOKEN>')")
    if settings.admin_token_generated:
        assert settings.admin_token is not None
        print(f"dev mode, generated admin token: {settings.admin_token.get_secret_value()}")
    sys.stdout.flush()
    # SIGTERM pauses the participants and flushes every step first (server/serving.py), then exits 0.
    serve(app, settings.host, settings.http_port, log_level=args.log_level)


def cmd_migrate(args: argparse.Namespace) -> None:
    from alembic.util import CommandError

    from server.db.engine import safe_url
    from server.db.migrate import current_revision, head_revision, upgrade
    from server.settings import DatabaseSettings

    url = args.db or DatabaseSettings().database_url  # no admin token needed to migrate
    before = current_revision(url)
    try:
        upgrade(url)
    except CommandError as exc:  # e.g. a revision this code does not know: the database is from a newer release
        raise CliError(f"{exc} (is the database newer than this version of the platform?)") from exc
    after = current_revision(url)
    _emit({"database": safe_url(url), "from": before or "empty", "to": after, "head": head_revision()}, args.json)


def cmd_simulate_study(args: argparse.Namespace) -> None:
    from server.headless import simulate_study, study_source
    from server.settings import Settings

    try:
        source = study_source(args.study)
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from exc
    url = args.db or Settings(dev=True).database_url
    result = simulate_study(url, source, args.participants, seed=args.seed)
    _emit(
        {
            "study": result.slug,
            "participants": result.participants,
            "seconds": round(result.seconds, 2),
            "steps_written": result.steps_written,
        },
        args.json,
    )


def cmd_feasibility(args: argparse.Namespace) -> None:
    from server.headless import study_source
    from study.definition import load_study
    from study.feasibility import feasibility

    try:
        definition = load_study(study_source(args.study))
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from exc
    table = feasibility(definition, participants=args.participants, seed=args.seed)
    if args.json:
        _emit(
            {
                "study": definition.slug,
                "robot_speed_mps": definition.pace.robot_speed,
                "participants_per_model": args.participants,
                "success": {
                    m: {c: vars(cell) | {"rate": cell.rate} for c, cell in row.items()} for m, row in table.items()
                },
            },
            True,
        )
        return
    conditions = definition.conditions
    print(
        f"{definition.slug}: {definition.pace.robot_speed:g} m/s at {definition.control_rate_hz} Hz, "
        f"{args.participants} scripted participant(s) per user model; success = every subgoal, then the goal"
    )
    width = max(len(m) for m in table) + 2
    print(f"{'user model':<{width}}" + "".join(f"{c:>22}" for c in conditions))
    for model, row in table.items():
        cells = (f"{row[c].successes}/{row[c].trials} ({row[c].rate:.0%})" for c in conditions)
        print(f"{model:<{width}}" + "".join(f"{cell:>22}" for cell in cells))


def cmd_bench_frame(args: argparse.Namespace) -> None:
    from server.bench_frame import bench_frame

    result = bench_frame(args.frames)
    if args.json:
        _emit(result, True)
        return
    for task, figures in result.items():
        print(
            f"{task:>16}: {figures['us_per_frame']:.0f} us and {figures['messages_per_frame']:.1f} scene messages "
            f"a frame ({figures['ratio_to_goal_nav_2d']:.1f}x the 2-D robot's)"
        )


def cmd_bench_platform(args: argparse.Namespace) -> None:
    from server.bench_platform import PlatformBenchError, bench_platform

    levels = [int(n) for n in args.participants.split(",")]
    if args.soak_minutes:
        _soak(levels, args)
        return
    try:
        results = bench_platform(levels, args.seconds, args.db, args.instances, args.watchers, args.study)
    except PlatformBenchError as exc:
        raise CliError(str(exc)) from exc
    holding = [r["participants"] for r in results if r["interval_ms_p99"] <= args.p99_limit_ms]
    summary = {
        "levels": results,
        "p99_limit_ms": args.p99_limit_ms,
        "max_participants_holding": max(holding, default=0),
    }
    if args.json:
        _emit(summary, True)
        return
    for r in results:
        print(
            f"{r['participants']:>4} participants, {r.get('watchers', 0)} watching: "
            f"step interval p50 {r['interval_ms_p50']:.1f} ms, "
            f"p99 {r['interval_ms_p99']:.1f} ms, max {r['interval_ms_max']:.0f} ms, "
            f"{r['steps_per_s']:.0f} steps/s logged"
        )
    print(f"largest level holding p99 <= {args.p99_limit_ms} ms: {summary['max_participants_holding']}")


def _study_names(name: str | None) -> tuple[str | None, tuple[str, ...]]:
    """A study argument as every command reads it: a slug, or a study file / shipped study (``demo``) and its slug."""
    from server.headless import study_slug

    slug = study_slug(name) if name is not None else None
    return name, (slug,) if slug is not None and slug != name else ()


def _pilot(pilot: str) -> tuple[str | None, Path | None]:
    """``--pilot``/``--export``-style input: an export (a zip or a folder on disk), else a database URL."""
    path = Path(pilot)
    return (None, path) if path.suffix == ".zip" or path.is_dir() else (pilot, None)


def _soak(levels: list[int], args: argparse.Namespace) -> None:
    from server.bench_soak import soak

    if len(levels) != 1 or args.instances != 1:
        raise CliError("--soak-minutes runs one level (--participants N) on one instance")
    result = soak(levels[0], args.soak_minutes, args.db, args.study)
    if args.json:
        _emit(result, True)
        return
    print(
        f"{result['participants']} participants for {result['minutes']:g} min "
        f"({result['participants_finished']} finished the study): RSS {result['rss_mib_start']:.0f} MiB after "
        f"minute 1, {result['rss_mib_middle']:.0f} in the middle, {result['rss_mib_end']:.0f} at the end "
        f"({result['rss_growth_pct_after_minute_1']:+.1f}%); live sessions at the end {result['live_sessions_at_end']}"
    )
    for m in result["per_minute"]:
        print(
            f"  minute {m['minute']:>3}: p99 {m['interval_ms_p99']:.1f} ms, max {m['interval_ms_max']:.0f} ms, "
            f"{m['steps']} steps, writer backlog up to {m['writer_pending_max']:.0f}"
        )


def cmd_analyze(args: argparse.Namespace) -> None:
    from analysis.analyze import AnalysisError, analyze
    from server.settings import DatabaseSettings

    if args.export is None and args.study is None:
        raise CliError("give --study (a slug, or a study file or shipped study such as 'demo'), or --export FILE")
    name, aliases = _study_names(args.study)
    url = None if args.export else args.db or DatabaseSettings().database_url  # no admin token needed to read
    out = Path(args.out)
    try:
        result = analyze(url, name, out, metric=args.metric, export=args.export and Path(args.export), aliases=aliases)
    except AnalysisError as exc:
        raise CliError(str(exc)) from exc
    per = result.summary["per_condition"]
    summary: dict[str, Any] = {"study": result.study["slug"], "participants": result.summary["n_participants"]}
    for c in result.conditions:
        pooled = per[c]["success_pooled"]
        lo, hi = pooled["wilson_ci95"]
        shown = f"{pooled['rate']:.3g} [{lo:.3g}, {hi:.3g}]" if pooled["rate"] is not None else "–"
        summary[f"success {c}"] = shown if not args.json else pooled
    summary |= {"report": str(result.report), "seconds": round(result.seconds, 2)}
    _emit(summary | ({"problems": result.problems} if args.json else {}), args.json)
    if result.problems:  # what could be computed is written; the rest is one line and exit code 2
        raise CliError(f"{'; '.join(result.problems)} (the rest is in {out})")


def cmd_power(args: argparse.Namespace) -> None:
    from analysis.analyze import AnalysisError, load_source, run_pilot
    from analysis.power import PowerError, power, write

    name, aliases = _study_names(args.study)
    db, export = _pilot(args.pilot)
    try:
        source = load_source(db, name, export=export, aliases=aliases)
        plan, conditions, trials, predictions, measures = run_pilot(source, args.metric)
        result = power(plan, conditions, trials, predictions, measures, args.n, args.replicates, args.seed)
    except (AnalysisError, PowerError) as exc:
        raise CliError(str(exc)) from exc
    paths = write(result | {"pilot": source.where, "study": source.study["slug"]}, Path(args.out))
    if args.json:
        _emit(result | {k: str(v) for k, v in paths.items()}, True)
        return
    print(
        f"power of the planned contrasts of {source.study['slug']} ({source.where}), {args.replicates} studies per n:"
    )
    print(f"{'contrast':<48} {'test':<9} " + " ".join(f"{n:>5}" for n in result["sizes"]))
    for c in result["contrasts"]:
        print(f"{c['contrast']:<48} {c['test']:<9} " + " ".join(f"{p['power']:>5.2f}" for p in c["power"]))
    if result["not_simulated"]:
        print(f"not simulated (planned correlations): {', '.join(result['not_simulated'])}")
    print(f"wrote {paths['figure']} and {paths['json']}")


def cmd_bench_models(args: argparse.Namespace) -> None:
    from analysis.montecarlo import false_positive_rates
    from analysis.simulation import Components

    components = Components(args.participant_var, args.pc_var, args.layout_var, args.residual_var)
    result = false_positive_rates(args.participants, args.replicates, components, alpha=args.alpha, seed=args.seed)
    if args.json:
        _emit(result, True)
        return
    print(
        f"false-positive rate of '{result['contrast']}' at alpha {args.alpha}, n = {args.participants}, "
        f"{args.replicates} null studies, participant × condition variance {args.pc_var} (seed {args.seed}):"
    )
    for r in result["rates"]:
        print(f"  {r['false_positive_rate']:.3f} ± {r['se']:.3f}  {r['structure']}")
    print(f"{result['seconds']} s")


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(n) for n in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) < 3:
        raise argparse.ArgumentTypeError(f"every n must be at least 3, got {text!r}")
    return sizes


_VARIANT_HELP = f"one of {', '.join(VARIANTS)} (or a variant of a task in IODA_TASKS)"


def _variant(text: str) -> str:
    """A training variant of some task: the shipped ones without an import, plug-in tasks' through the registry."""
    if text in VARIANTS:
        return text
    try:
        from policies.tasks import all_variants
    except ValueError as exc:  # a task module in IODA_TASKS that does not satisfy the interface: say what it lacks
        raise argparse.ArgumentTypeError(str(exc)) from None
    if text not in all_variants():
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from {', '.join(all_variants())})")
    return text


def _task(text: str) -> str:
    if text in TASKS:
        return text
    try:
        from policies.tasks import names
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None

    if text not in names():
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from {', '.join(names())})")
    return text


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ioda", description="IODA study platform: policies, simulation, studies, analysis.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def add(name: str, fn: Callable[[argparse.Namespace], None], help_: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(fn=fn)
        p.add_argument("--json", action="store_true", help="print machine-readable JSON")
        return p

    p = add("train", cmd_train, "Train a SAC policy for one variant and record it in the manifest.")
    p.add_argument("--variant", required=True, type=_variant, metavar="VARIANT", help=_VARIANT_HELP)
    p.add_argument("--timesteps", type=_positive, default=60_000)
    p.add_argument("--seed", type=int, default=0, help="training seed: 0 is the study's policy, others get seed-N/")

    p = add("rollouts", cmd_rollouts, "Record the rollout history D (autonomous rollouts) of each policy.")
    p.add_argument("--variant", action="append", type=_variant, help="default: --task's, else every trained variant")
    p.add_argument("--task", type=_task, help=f"one of {', '.join(TASKS)}: its variants")
    p.add_argument("--policy-seeds", help="training seeds, comma-separated (default: every trained one)")
    p.add_argument("--episodes", type=_positive, default=1000)
    p.add_argument("--seed", type=int, default=1, help="seed of the rollouts' starts and goals")

    p = add("fit-ood", cmd_fit_ood, "Fit the Deep SVDD detector on D and calibrate the thresholds.")
    p.add_argument("--variant", action="append", type=_variant, help="default: --task's, else every trained variant")
    p.add_argument("--task", type=_task, help=f"one of {', '.join(TASKS)}: its variants")
    p.add_argument("--policy-seeds", help="training seeds, comma-separated (default: every trained one)")
    p.add_argument("--quantile", type=float, default=0.99, help="threshold quantile of held-out scores")
    p.add_argument("--epochs", type=_positive, default=SVDD_EPOCHS)
    p.add_argument("--seed", type=int, default=0)

    p = add("simulate", cmd_simulate, "Scripted-user episodes on novel tasks under one condition.")
    p.add_argument("--condition", required=True, choices=CONDITIONS)
    p.add_argument("--variant", required=True, type=_variant, metavar="VARIANT", help=_VARIANT_HELP)
    p.add_argument("--task", type=_task, help="the variant's task (checked; default: the one it belongs to)")
    p.add_argument("--episodes", type=_positive, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--detector", choices=("deep-svdd", "knn"), default="deep-svdd")
    p.add_argument("--projection", choices=PROJECTIONS, default=None, help="IODA's d (default: the shipped default)")
    p.add_argument("--policy-seeds", help="training seeds, comma-separated (default: every shipped one)")
    p.add_argument("--tremor", type=float, default=0.0, help="std of the user's tremor (action units)")
    p.add_argument("--lag", type=int, default=0, help="the user's reaction lag in control ticks")
    p.add_argument(
        "--beyond",
        type=float,
        nargs=2,
        default=None,
        metavar=("MIN", "MAX"),
        help="goal-nav-2d: how far beyond the workspace edge the subgoals lie (default 0.2 0.4)",
    )
    p.add_argument("--pots", type=_positive, default=None, help="plant-watering: flower pots per layout (default 2)")

    p = add("figure1", cmd_figure1, "Reproduce the paper's Figure 1 on every policy seed (PNG + JSON).")
    p.add_argument("--out", default="out/figure1", help="output folder (default: out/figure1)")
    p.add_argument("--episodes", type=_positive, default=100)
    p.add_argument("--seed", type=int, default=0, help="seed of the layouts and the user")
    p.add_argument("--policy-seeds", help="training seeds, comma-separated (default: every shipped one)")

    p = add("figure", cmd_figure, "A task's result like Figure 1: its conditions on novel tasks (PNG + JSON).")
    p.add_argument("--task", required=True, type=_task, help=f"one of {', '.join(TASKS)} (goal-nav-2d: figure1)")
    p.add_argument("--out", default=None, help="output folder (default: out/figure-TASK)")
    p.add_argument("--episodes", type=_positive, default=200)
    p.add_argument("--seed", type=int, default=0, help="seed of the layouts and the user")
    p.add_argument("--policy-seeds", help="training seeds, comma-separated (default: every shipped one)")

    p = add("serve", cmd_serve, "Run the study platform: FastAPI and the viser scene, one public origin.")
    p.add_argument(
        "--study", action="append", help="a study YAML file (repeatable); default: the demo and the watering studies"
    )
    p.add_argument("--dev", action="store_true", help="development mode: generate and print an admin token")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))

    p = add("migrate", cmd_migrate, "Apply the database migrations (Alembic) up to this version; serve does it too.")
    p.add_argument("--db", help="SQLAlchemy URL (default: DATABASE_URL, else the embedded SQLite file)")

    p = add("simulate-study", cmd_simulate_study, "Run scripted participants through a study into the database.")
    p.add_argument("--study", required=True, help="a study YAML file, or the slug of a shipped study")
    p.add_argument("--participants", type=_positive, required=True)
    p.add_argument("--db", help="SQLAlchemy URL (default: DATABASE_URL, else the embedded SQLite file)")
    p.add_argument("--seed", type=int, default=0)

    p = add("feasibility", cmd_feasibility, "Can people do the study? Success per user model and condition.")
    p.add_argument("--study", required=True, help="a study YAML file, or the slug of a shipped study")
    p.add_argument("--participants", type=_positive, default=4, help="scripted participants per user model")
    p.add_argument("--seed", type=int, default=0)

    p = add("bench-frame", cmd_bench_frame, "What one participant's frame costs the server, per task.")
    p.add_argument("--frames", type=_positive, default=2000, help="frames of one trial drawn per task and round")

    p = add("bench-platform", cmd_bench_platform, "Concurrent headless participants in teleop through the server.")
    p.add_argument("--participants", default="10,25,50", help="comma-separated concurrency levels")
    p.add_argument("--seconds", type=float, default=20.0, help="teleop time measured per level")
    p.add_argument("--p99-limit-ms", type=float, default=60.0)
    p.add_argument(
        "--study",
        choices=("demo", "watering"),
        default="demo",
        help="whose scene the participants are served: the demo's 2-D robot, or the watering study's arm",
    )
    p.add_argument("--db", help="SQLAlchemy URL to use instead of a fresh SQLite file per level")
    p.add_argument(
        "--instances", type=_positive, default=1, help="app processes on the one database, behind nginx (as in compose)"
    )
    p.add_argument(
        "--watchers",
        type=int,
        default=0,
        help="after the plain window, a second one while N console viewers watch N participants live",
    )
    p.add_argument(
        "--soak-minutes",
        type=float,
        default=0.0,
        help="a soak instead: --participants N in the study at once (each leaving replaced) for this long",
    )

    p = add("analyze", cmd_analyze, "Analyse a study: tidy tables, measures, statistics, figures and report.html.")
    p.add_argument("--study", help="the study's slug, or its YAML file or shipped name (demo); optional with --export")
    p.add_argument("--out", required=True, help="output folder (replaced as a whole by a successful run)")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--db", help="SQLAlchemy URL (default: DATABASE_URL, else the embedded SQLite file)")
    source.add_argument("--export", help="an admin export zip (or its unzipped folder) instead of the database")
    p.add_argument("--metric", choices=("l1", "l2", "linf"), default="l1", help="d of the prediction error")

    p = add("power", cmd_power, "Power of the planned contrasts over a range of n, simulated from a pilot.")
    p.add_argument("--pilot", required=True, help="the pilot: a SQLAlchemy URL, or an export zip or folder")
    p.add_argument("--study", required=True, help="the study's slug, or its YAML file or shipped name (demo)")
    p.add_argument("--n", type=_sizes, default=[6, 12, 18, 24, 30, 36, 48, 60], help="comma-separated sample sizes")
    p.add_argument("--replicates", type=_positive, default=200, help="simulated studies per n")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/power", help="folder for power.png and power.json")
    p.add_argument("--metric", choices=("l1", "l2", "linf"), default="l1", help="d of the prediction error")

    p = add("bench-models", cmd_bench_models, "Monte Carlo false-positive rates of the mixed models' condition test.")
    p.add_argument("--participants", type=_positive, default=18)
    p.add_argument("--replicates", type=_positive, default=400)
    p.add_argument("--pc-var", type=float, default=0.2, help="participant × condition variance")
    p.add_argument("--participant-var", type=float, default=0.5)
    p.add_argument("--layout-var", type=float, default=0.1)
    p.add_argument("--residual-var", type=float, default=1.0)
    p.add_argument("--alpha", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=0)

    p = add("bench", cmd_bench, "Benchmark the IODA decision and batched simulation.")
    p.add_argument("--variant", type=_variant, default=None, help="default: exit-penalty, or --task's first variant")
    p.add_argument("--task", type=_task, help="benchmark this task at its shipped |D| (default: goal-nav-2d, |D| 100k)")
    p.add_argument("--history-states", type=_positive, default=None, help="with --task: grow D to this many states")
    p.add_argument("--seed", type=int, default=0)
    return parser


def _expected_errors() -> tuple[type[BaseException], ...]:
    """Failures that are the user's input or environment, not bugs: one line each, exit code 2."""
    from policies.artefacts import ArtefactError

    errors: list[type[BaseException]] = [CliError, ArtefactError, ValueError]
    if "server.settings" in sys.modules or "server.db" in sys.modules:
        from server.db.crud import CrudError
        from server.db.engine import DatabaseUrlError
        from server.platform import PlatformError
        from server.settings import SettingsError

        errors += [SettingsError, DatabaseUrlError, CrudError, PlatformError]
    return tuple(errors)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.fn(args)
    except _expected_errors() as exc:
        print(f"ioda {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
