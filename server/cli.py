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

VARIANTS = ("exit-penalty", "return-first")
CONDITIONS = ("naive", "ioda", "always-project")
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


def cmd_rollouts(args: argparse.Namespace) -> None:
    from policies.pipeline import record_rollouts

    for variant in args.variant or VARIANTS:
        _emit({"variant": variant, **record_rollouts(variant, episodes=args.episodes, seed=args.seed)}, args.json)


def cmd_fit_ood(args: argparse.Namespace) -> None:
    from policies.ood import SVDDConfig
    from policies.pipeline import fit_ood

    for variant in args.variant or VARIANTS:
        info = fit_ood(variant, SVDDConfig(epochs=args.epochs, seed=args.seed), quantile=args.quantile)
        _emit({"variant": variant, **{k: v for k, v in info.items() if not isinstance(v, dict)}}, args.json)


def cmd_simulate(args: argparse.Namespace) -> None:
    from policies.bundle import load_bundle
    from policies.layouts import figure1_layouts
    from policies.partition import Partition
    from policies.simulate import Expectation, simulate
    from policies.users import ScriptedUser, UserConfig

    bundle = load_bundle(args.variant)
    user = ScriptedUser(UserConfig(tremor_std=args.tremor, lag_steps=args.lag, seed=args.seed))
    result = simulate(
        bundle.controller(args.condition, detector=args.detector),
        bundle.variant,
        figure1_layouts(args.episodes, seed=args.seed, beyond=tuple(args.beyond)),
        user,
        Partition(),
        Expectation(bundle.history, bundle.projector),
    )
    _emit({"condition": args.condition, "variant": args.variant, **result.summary()}, args.json)


def cmd_figure1(args: argparse.Namespace) -> None:
    from analysis.figure1 import figure1

    summary = figure1(Path(args.out), episodes=args.episodes, seed=args.seed)
    for key in ("ioda", "naive_exit_penalty", "naive_return_first"):
        print(f"{key:>20}: success {summary[key]['success_rate']:.1%} over {summary[key]['episodes']} tasks")
    print(f"wrote {Path(args.out) / 'figure1.png'} and {Path(args.out) / 'figure1.json'}")


def cmd_bench(args: argparse.Namespace) -> None:
    from policies.bench import BenchConfig, run_bench
    from policies.bundle import load_bundle

    _emit(run_bench(load_bundle(args.variant), BenchConfig(seed=args.seed)), args.json)


def cmd_serve(args: argparse.Namespace) -> None:
    from server.app import create_app
    from server.db.engine import make_engine
    from server.headless import DEMO_STUDY, study_source
    from server.serving import serve
    from server.settings import Settings
    from study.definition import load_study

    settings = Settings(dev=True) if args.dev else Settings()
    try:
        sources = [study_source(s) for s in (args.study or [str(DEMO_STUDY)])]
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from exc
    slugs = [load_study(src).slug for src in sources]  # validate before anything starts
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


def cmd_bench_platform(args: argparse.Namespace) -> None:
    from server.bench_platform import PlatformBenchError, bench_platform

    levels = [int(n) for n in args.participants.split(",")]
    try:
        results = bench_platform(levels, args.seconds, args.db, args.instances)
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
            f"{r['participants']:>4} participants: step interval p50 {r['interval_ms_p50']:.1f} ms, "
            f"p99 {r['interval_ms_p99']:.1f} ms, max {r['interval_ms_max']:.0f} ms, "
            f"{r['steps_per_s']:.0f} steps/s logged"
        )
    print(f"largest level holding p99 <= {args.p99_limit_ms} ms: {summary['max_participants_holding']}")


def cmd_analyze(args: argparse.Namespace) -> None:
    from analysis.analyze import AnalysisError, analyze
    from server.settings import DatabaseSettings

    url = args.db or DatabaseSettings().database_url  # no admin token needed to read
    out = Path(args.out)
    try:
        result = analyze(url, args.study, out, metric=args.metric)
    except AnalysisError as exc:
        raise CliError(str(exc)) from exc
    per = result.summary["per_condition"]
    summary: dict[str, Any] = {
        "study": result.study["slug"],
        "participants": result.summary["n_participants"],
        **{f"success {c}": per[c]["success_pooled"]["rate"] for c in result.conditions},
        "report": str(result.report),
        "seconds": round(result.seconds, 2),
    }
    _emit(summary | ({"problems": result.problems} if args.json else {}), args.json)
    if result.problems:  # what could be computed is written; the rest is one line and exit code 2
        raise CliError(f"{'; '.join(result.problems)} (the rest is in {out})")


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
    p.add_argument("--variant", required=True, choices=VARIANTS)
    p.add_argument("--timesteps", type=_positive, default=60_000)
    p.add_argument("--seed", type=int, default=0)

    p = add("rollouts", cmd_rollouts, "Record the rollout history D (autonomous rollouts) of each policy.")
    p.add_argument("--variant", action="append", choices=VARIANTS, help="default: every variant")
    p.add_argument("--episodes", type=_positive, default=1000)
    p.add_argument("--seed", type=int, default=1)

    p = add("fit-ood", cmd_fit_ood, "Fit the Deep SVDD detector on D and calibrate the thresholds.")
    p.add_argument("--variant", action="append", choices=VARIANTS, help="default: every variant")
    p.add_argument("--quantile", type=float, default=0.99, help="threshold quantile of held-out scores")
    p.add_argument("--epochs", type=_positive, default=SVDD_EPOCHS)
    p.add_argument("--seed", type=int, default=0)

    p = add("simulate", cmd_simulate, "Scripted-user episodes on novel tasks under one condition.")
    p.add_argument("--condition", required=True, choices=CONDITIONS)
    p.add_argument("--variant", required=True, choices=VARIANTS)
    p.add_argument("--episodes", type=_positive, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--detector", choices=("deep-svdd", "knn"), default="deep-svdd")
    p.add_argument("--tremor", type=float, default=0.0, help="std of the user's tremor (action units)")
    p.add_argument("--lag", type=int, default=0, help="the user's reaction lag in control ticks")
    p.add_argument(
        "--beyond",
        type=float,
        nargs=2,
        default=(0.2, 0.4),
        metavar=("MIN", "MAX"),
        help="how far beyond the workspace edge the subgoals lie",
    )

    p = add("figure1", cmd_figure1, "Reproduce the paper's Figure 1 (PNG + JSON).")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=_positive, default=100)
    p.add_argument("--seed", type=int, default=0)

    p = add("serve", cmd_serve, "Run the study platform: FastAPI and the viser scene, one public origin.")
    p.add_argument("--study", action="append", help="a study YAML file (repeatable); default: the demo study")
    p.add_argument("--dev", action="store_true", help="development mode: generate and print an admin token")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))

    p = add("migrate", cmd_migrate, "Apply the database migrations (Alembic) up to this version; serve does it too.")
    p.add_argument("--db", help="SQLAlchemy URL (default: DATABASE_URL, else the embedded SQLite file)")

    p = add("simulate-study", cmd_simulate_study, "Run scripted participants through a study into the database.")
    p.add_argument("--study", required=True, help="a study YAML file, or the slug of a shipped study")
    p.add_argument("--participants", type=_positive, required=True)
    p.add_argument("--db", help="SQLAlchemy URL (default: DATABASE_URL, else the embedded SQLite file)")
    p.add_argument("--seed", type=int, default=0)

    p = add("bench-platform", cmd_bench_platform, "Concurrent headless participants in teleop through the server.")
    p.add_argument("--participants", default="10,25,50", help="comma-separated concurrency levels")
    p.add_argument("--seconds", type=float, default=20.0, help="teleop time measured per level")
    p.add_argument("--p99-limit-ms", type=float, default=60.0)
    p.add_argument("--db", help="SQLAlchemy URL to use instead of a fresh SQLite file per level")
    p.add_argument(
        "--instances", type=_positive, default=1, help="app processes on the one database, behind nginx (as in compose)"
    )

    p = add("analyze", cmd_analyze, "Analyse a study: tidy tables, measures, statistics, figures and report.html.")
    p.add_argument("--study", required=True, help="the study's slug")
    p.add_argument("--out", required=True, help="output folder (created; its files are overwritten)")
    p.add_argument("--db", help="SQLAlchemy URL (default: DATABASE_URL, else the embedded SQLite file)")
    p.add_argument("--metric", choices=("l1", "l2", "linf"), default="l1", help="d of the prediction error")

    p = add("bench", cmd_bench, "Benchmark the IODA decision and batched simulation.")
    p.add_argument("--variant", choices=VARIANTS, default="exit-penalty")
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
