"""The ``ncd-bench`` command line.

One flat list of commands (``ncd-bench --help`` lists them, ``ncd-bench COMMAND --help`` their
options), in three groups: the world (``tasks``, ``assets``, ``scene``, ``scenes``,
``export-mjcf``, ``time-world``), the benchmark (``policies``, ``bench``, ``report``, ``eval-ap``,
``fit-objects``) and learning (``datagen``, ``train``, ``mine``, ``eval-ncd``, ``plot-ncd``).

Names: a one-word name is what the command lists or makes (``tasks``, ``assets``, ``policies``,
``scene``, ``scenes``, ``report``) or what it does (``bench``, ``datagen``, ``train``,
``mine``); a two-word name is a verb and its object, the verb first (``eval-ap``, ``eval-ncd``,
``plot-ncd``, ``fit-objects``, ``time-world``, ``export-mjcf``). Three commands were renamed to
follow that; their old names (:data:`OLD_NAMES`: ``figures-ncd``, ``object-fit``,
``bench-world``) still work for one more release, with a warning on stderr naming the new one.

Layout: each command is a parser and a handler ``_cmd_<name>(args) -> int``, registered together
(:func:`_command`; the handler is the parser's ``handler`` default), so :func:`main` parses and
calls ``args.handler``. The groups' parsers are set up in the order ``--help`` lists them, each
group followed by its handlers. A handler loads its inputs, calls the library and prints; what a
command computes lives in the library (e.g. ``scenes``: :func:`ncd_bench.captures.capture_scenes`,
``export-mjcf``: :func:`ncd_bench.export.export_scene`).

Every command fails with a one-line ``error: ...`` message and exit status 2 on bad input
(unknown task key, missing file, bad YAML, unknown object), never with a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, get_args

from ncd_bench.config import ProtocolSplit
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.rendering import RENDER_BACKENDS

log = logging.getLogger("ncd_bench")

Handler = Callable[[argparse.Namespace], int]

#: Old command names, still accepted for one more release (with a warning): old -> new.
OLD_NAMES = {"figures-ncd": "plot-ncd", "object-fit": "fit-objects", "bench-world": "time-world"}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _warn_old_name(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # as typed, for run.json: a results page can say which command made a folder
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    log.setLevel(logging.DEBUG if args.verbose else logging.INFO)
    try:
        return int(args.handler(args) or 0)
    except NcdBenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ncd-bench",
        description="MuJoCo benchmark for collision-aware 6-DoF grasping in clutter (UR10 + 2F-85).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _world_commands(sub)
    _benchmark_commands(sub)
    _learning_commands(sub)
    _verbose_anywhere(sub)
    return parser


def _command(
    sub: argparse._SubParsersAction, name: str, handler: Handler, help: str
) -> argparse.ArgumentParser:
    """A command's parser, with its handler and its old name (:data:`OLD_NAMES`) as an alias."""
    aliases = [old for old, new in OLD_NAMES.items() if new == name]
    p = sub.add_parser(name, help=help, aliases=aliases)
    p.set_defaults(handler=handler)
    return p


def _warn_old_name(argv: Sequence[str]) -> None:
    """Tell of an old command name on stderr. The command is the first word that is not an
    option (the main parser's only options, -v / --verbose, take no value)."""
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in OLD_NAMES:
        print(
            f"warning: '{command}' is an old name of '{OLD_NAMES[command]}' and goes after the "
            f"next release; use 'ncd-bench {OLD_NAMES[command]}'",
            file=sys.stderr,
        )


def _verbose_anywhere(sub: argparse._SubParsersAction) -> None:
    """``-v`` after the command too (``ncd-bench bench ... -v``). SUPPRESS: a subcommand that
    is not given ``-v`` leaves the main parser's value alone."""
    for command in dict.fromkeys(sub.choices.values()):  # an alias maps to the same parser
        command.add_argument(
            "-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="debug logging"
        )
        for action in command._actions:
            if isinstance(action, argparse._SubParsersAction):
                _verbose_anywhere(action)


def _add_task_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", help="task YAML path or shipped task name (see `ncd-bench tasks`)")


def _add_asset_workers_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--workers",
        type=_count,
        default=1,
        help="parallel processes (CoACD already uses every core through OpenMP)",
    )


# --- the world: tasks, object sets, scenes ------------------------------------------------------


def _world_commands(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub, "tasks", _cmd_tasks, help="list the shipped task configs, or validate and show one"
    )
    p.add_argument("task", nargs="?", help="a task to validate and print in full")

    assets = sub.add_parser(
        "assets", help="object sets: list, import YCB or any mesh folder, fetch YCB"
    )
    asub = assets.add_subparsers(dest="assets_command", required=True, metavar="ACTION")
    p = asub.add_parser("list", help="every object set and object that is ready")
    p.set_defaults(handler=_cmd_assets_list)
    p = asub.add_parser("build-procedural", help="generate and cache the built-in procedural set")
    p.set_defaults(handler=_cmd_assets_build_procedural)
    _add_asset_workers_arg(p)
    p = asub.add_parser(
        "import-ycb",
        help="import a folder in the official YCB layout (<id>/google_16k/textured.obj); "
        "objects without a published mass, and id-named folders the manifest does not list, "
        "get the manifest's default_density (with a warning for the latter)",
    )
    p.set_defaults(handler=_cmd_assets_import_ycb)
    p.add_argument("dir", type=Path)
    p.add_argument(
        "--ids",
        nargs="+",
        default=None,
        help="object ids or short names, e.g. 025_mug or mug, 065-a_cups or a_cups "
        "(default: every object folder found in DIR)",
    )
    _add_asset_workers_arg(p)
    p = asub.add_parser(
        "fetch-ycb", help="download official *_google_16k.tgz archives, then import"
    )
    p.set_defaults(handler=_cmd_assets_fetch_ycb)
    p.add_argument(
        "ids",
        nargs="*",
        help="ids or short names of assets/ycb/manifest.yaml, e.g. 035_power_drill or "
        "power_drill (default: every object with a google_16k archive)",
    )
    p.add_argument(
        "--dest", type=Path, default=None, help="download folder (default: in the cache)"
    )
    _add_asset_workers_arg(p)
    p = asub.add_parser("import-meshes", help="import any folder of .obj/.stl/.ply meshes as a set")
    p.set_defaults(handler=_cmd_assets_import_meshes)
    p.add_argument("dir", type=Path)
    p.add_argument("--set", required=True, dest="set_name", help="name of the new object set")
    p.add_argument("--density", type=_positive, default=500.0, help="kg/m^3 (default 500)")
    p.add_argument("--scale", type=_positive, default=1.0, help="mesh units to metres (e.g. 0.001)")
    _add_asset_workers_arg(p)

    p = _command(
        sub, "scene", _cmd_scene, help="generate one scene and capture it with the wrist camera"
    )
    _add_task_arg(p)
    p.add_argument("--seed", type=_natural, default=0)
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument("--backend", default="auto", choices=RENDER_BACKENDS)

    p = _command(
        sub, "scenes", _cmd_scenes, help="generate and capture every scene of a task's protocol"
    )
    _add_task_arg(p)
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument("--scenes", type=_count, default=None, help="override protocol.scenes")
    p.add_argument("--backend", default="auto", choices=RENDER_BACKENDS)

    p = _command(
        sub,
        "export-mjcf",
        _cmd_export_mjcf,
        help="write one scene (robot at home, objects settled) as a self-contained MJCF file",
    )
    _add_task_arg(p)
    p.add_argument("--seed", type=_natural, default=0, help="the scene's seed (default 0)")
    p.add_argument(
        "--out",
        type=_out_file,
        required=True,
        metavar="FILE.xml",
        help="the MJCF file to write; its meshes go to FILE_assets/ beside it",
    )

    p = _command(
        sub,
        "time-world",
        _cmd_time_world,
        help="time scene generation, rendering, fusion, asset import",
    )
    p.add_argument("--task", default="real_robot_table")
    p.add_argument("--scenes", type=_count, default=5)
    p.add_argument("--out", type=_out_dir, default=None, help="also write figures.json here")


def _cmd_tasks(args: argparse.Namespace) -> int:
    import yaml

    from ncd_bench.config import TASKS_DIR, load_task

    if args.task:
        print(yaml.safe_dump(load_task(args.task).to_dict(), sort_keys=False))
        return 0
    for path in sorted(TASKS_DIR.glob("*.yaml")):
        task = load_task(path)
        print(f"{path.stem:20s} {task.description}")
    return 0


def _cmd_assets_list(args: argparse.Namespace) -> int:
    from ncd_bench import assets

    for name, objects in assets.available_object_sets().items():
        print(f"{name} ({len(objects)} objects)")
        for obj in objects:
            print(f"  {obj}")
    return 0


def _cmd_assets_build_procedural(args: argparse.Namespace) -> int:
    from ncd_bench import assets

    return _print_loaded(assets.load_object_set("procedural", workers=args.workers, progress=True))


def _cmd_assets_import_ycb(args: argparse.Namespace) -> int:
    from ncd_bench import assets

    return _print_loaded(assets.import_ycb(args.dir, args.ids, workers=args.workers, progress=True))


def _cmd_assets_fetch_ycb(args: argparse.Namespace) -> int:
    from ncd_bench import assets

    dest = args.dest or assets.cache_dir() / "downloads" / "ycb"
    folder = assets.fetch_ycb(args.ids or None, dest)
    return _print_loaded(
        assets.import_ycb(folder, args.ids or None, workers=args.workers, progress=True)
    )


def _cmd_assets_import_meshes(args: argparse.Namespace) -> int:
    from ncd_bench import assets

    return _print_loaded(
        assets.import_meshes(
            args.dir,
            args.set_name,
            density=args.density,
            scale=args.scale,
            workers=args.workers,
            progress=True,
        )
    )


def _print_loaded(loaded: Sequence[Any]) -> int:
    from ncd_bench import assets

    for a in loaded:
        print(f"{a.object_set}/{a.name}: {a.mass * 1000:.0f} g, {len(a.hulls)} hulls")
    print(f"{len(loaded)} objects ready in {assets.cache_dir()}")
    return 0


def _cmd_scene(args: argparse.Namespace) -> int:
    from ncd_bench.captures import SCENE_FILES, capture_scene
    from ncd_bench.config import load_task

    info = capture_scene(load_task(args.task), args.seed, args.out, args.backend)
    print(json.dumps(info, indent=2))
    print(f"wrote {', '.join(SCENE_FILES)} to {args.out}")
    return 0


def _cmd_scenes(args: argparse.Namespace) -> int:
    from ncd_bench.captures import capture_scenes
    from ncd_bench.config import load_task

    done = capture_scenes(
        load_task(args.task), args.out, scenes=args.scenes, backend=args.backend, progress=True
    )
    print(f"{done.scenes} scenes of '{done.task}' ({done.object_set} objects) in {done.out}")
    return 0


def _cmd_export_mjcf(args: argparse.Namespace) -> int:
    from ncd_bench.config import load_task
    from ncd_bench.export import assets_dir, export_scene

    out = export_scene(load_task(args.task), args.seed, args.out)
    print(f"scene -> {out}, meshes -> {assets_dir(out)}")
    print(
        f"view it: python -m mujoco.viewer --mjcf {shlex.quote(str(out))}, then "
        "Simulation > Load key (key 0, 'home': the robot at home, the objects settled)"
    )
    return 0


def _cmd_time_world(args: argparse.Namespace) -> int:
    from ncd_bench.world_timing import run_world_timing

    run_world_timing(args.task, n_scenes=args.scenes, out=args.out)
    return 0


# --- the benchmark: policies, runs and their reports ---------------------------------------------


def _benchmark_commands(sub: argparse._SubParsersAction) -> None:
    _command(sub, "policies", _cmd_policies, help="list the available grasp policies")

    p = _command(
        sub, "bench", _cmd_bench, help="run a task's grasping protocol for one or more policies"
    )
    _add_task_arg(p)
    p.add_argument(
        "--policy",
        action="append",
        required=True,
        dest="policies",
        help="policy name (repeatable); see `ncd-bench policies`",
    )
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument(
        "--workers", type=_count, default=1, help="local worker processes (one scene each)"
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run scenes on a Ray cluster ('auto', an address, or 'local')",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--scenes", type=_count, default=None, help="override protocol.scenes")
    p.add_argument("--backend", default="auto", choices=RENDER_BACKENDS)
    p.add_argument(
        "--video",
        type=_natural,
        default=0,
        metavar="N",
        nargs="?",
        const=1,
        help="record MP4 videos of every attempt of the first N scenes (bare --video: 1; "
        "default: none)",
    )
    p.add_argument(
        "--check",
        type=Path,
        default=None,
        metavar="BASELINE_REPORT",
        help="exit 1 when a policy's success rate falls below the baseline's minus --tolerance",
    )
    p.add_argument("--tolerance", type=_nonnegative, default=0.05)
    p.add_argument(
        "--split",
        choices=get_args(ProtocolSplit),
        default=None,
        help="override protocol.split: dev (the seeds policies are tuned on) or test (held-out "
        "seeds, only for the final figures of shipped weights); recorded in run.json and the "
        "report",
    )

    p = _command(
        sub,
        "report",
        _cmd_report,
        help="results pages from benchmark folders: their tables with where and how each was "
        "measured (--md), and a self-contained report.html in each folder (--html)",
    )
    p.add_argument(
        "dirs", nargs="+", type=Path, metavar="OUT_DIR", help="folders of `ncd-bench bench --out`"
    )
    p.add_argument(
        "--md",
        type=Path,
        default=None,
        metavar="PATH",
        help="write the tables to this Markdown page; a page with the generated-part markers "
        "keeps the text around them",
    )
    p.add_argument(
        "--html",
        action="store_true",
        help="also write OUT_DIR/report.html: tables, plots, per-scene outcome strips, videos, "
        "failures by reason (no external resources)",
    )

    p = _command(
        sub,
        "eval-ap",
        _cmd_eval_ap,
        help="AP_mu of policies on a task's scenes (GraspNet protocol)",
    )
    _add_task_arg(p)
    p.add_argument("--policy", action="append", required=True, dest="policies")
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument("--scenes", type=_count, default=None, help="override protocol.scenes")

    p = _command(
        sub,
        "fit-objects",
        _cmd_fit_objects,
        help="lift rate of each object alone on the table (which objects fit the gripper)",
    )
    _add_task_arg(p)
    p.add_argument("--set", default=None, dest="object_set", help="default: the task's set")
    p.add_argument("--objects", nargs="+", default=None, help="only these objects")
    p.add_argument(
        "--policy", action="append", dest="policies", default=None, help="default: label-oracle"
    )
    p.add_argument("--drops", type=_count, default=10, help="single-object scenes per object")
    p.add_argument("--attempts", type=_count, default=3, help="grasp attempts per drop")
    p.add_argument("--min-rate", type=_fraction, default=0.8, help="share of drops lifted to fit")
    p.add_argument("--workers", type=_count, default=2, help="worker processes (default 2)")
    p.add_argument("--out", type=_out_dir, required=True)


def _cmd_policies(args: argparse.Namespace) -> int:
    from ncd_bench.policy_api import available_policies

    print("\n".join(available_policies()))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from ncd_bench.runner import check_regression, load_baseline, run_benchmark

    if args.check is not None:  # read before the run, not after it
        load_baseline(args.check)
    report = run_benchmark(
        args.task,
        args.policies,
        args.out,
        workers=args.workers,
        resume=args.resume,
        ray_address=args.ray,
        scenes=args.scenes,
        backend=args.backend,
        video_scenes=args.video,
        split=args.split,
        command=shlex.join(["ncd-bench", *args.argv]),
    )
    print((args.out / "report.md").read_text())
    print(
        f"results: {args.out / 'results.jsonl'}, report: {args.out / 'report.json'}, plots: rates.png, scenes.png"
    )
    if args.check is not None:
        problems = check_regression(report, args.check, args.tolerance)
        if problems:
            print("regression check FAILED:\n  " + "\n  ".join(problems), file=sys.stderr)
            return 1
        print(f"regression check passed (tolerance {args.tolerance})")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from ncd_bench import results_page

    if args.md is None and not args.html:
        raise NcdBenchError("report: nothing to write; give --md PATH, --html, or both")
    # every folder read before anything is written: a bad one leaves no half-made pages
    folders = [results_page.load_folder(d) for d in args.dirs]
    if args.md is not None:
        command = shlex.join(
            ["ncd-bench", "report", *map(str, args.dirs), "--md", str(args.md)]
            + (["--html"] if args.html else [])
        )
        print(f"tables -> {results_page.write_markdown(folders, args.md, command=command)}")
    if args.html:
        for folder in folders:
            print(f"page -> {results_page.write_html(folder)}")
    return 0


def _cmd_eval_ap(args: argparse.Namespace) -> int:
    from ncd_bench.evaluation import evaluate_ap_task
    from ncd_bench.policy_api import make_policy

    for name in args.policies:
        make_policy(name)
    evaluate_ap_task(args.task, args.policies, args.out, scenes=args.scenes)
    print((args.out / "ap.md").read_text())
    return 0


def _cmd_fit_objects(args: argparse.Namespace) -> int:
    from ncd_bench.object_fit import fit_markdown, measure_object_fit

    result = measure_object_fit(
        args.task,
        args.out,
        object_set=args.object_set,
        names=args.objects,
        policies=args.policies or ["label-oracle"],
        drops=args.drops,
        attempts=args.attempts,
        min_rate=args.min_rate,
        workers=args.workers,
    )
    print(fit_markdown(result))
    return 0


# --- learning: training data, training, the learned detector's evaluation ------------------------


def _learning_commands(sub: argparse._SubParsersAction) -> None:
    p = _command(
        sub,
        "datagen",
        _cmd_datagen,
        help="training shards of a task (grasp labels, graspness, NCD pairs)",
    )
    _add_task_arg(p)
    p.add_argument("--scenes", type=_count, required=True)
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument("--workers", type=_count, default=1)
    p.add_argument("--no-resume", action="store_true", help="regenerate every shard")
    p.add_argument("--backend", default="auto", choices=RENDER_BACKENDS)
    p.add_argument(
        "--split",
        default="train",
        choices=["train", "test-seen", "test-novel"],
        help="training scenes, or held-out scenes of the seen / the novel objects",
    )
    p.add_argument(
        "--physics-trials",
        type=int,
        default=0,
        help="label candidates executed in physics per scene (loss.trial_quality trains on them)",
    )

    p = _command(sub, "train", _cmd_train, help="train the NCD grasp network on datagen shards")
    p.add_argument("config", type=Path, help="training YAML (e.g. tasks/train/ncd.yaml)")
    p.add_argument("--resume", action="store_true", help="continue from the run's last.pt")
    p.add_argument("--epochs", type=_count, default=None, help="override epochs")
    p.add_argument(
        "--data",
        nargs="+",
        default=None,
        help="override data: one or more folders (relative to the config)",
    )
    p.add_argument("--out", default=None, help="override out (relative to the config)")
    p.add_argument("--max-minutes", type=_positive, default=None, help="stop after this long")
    p.add_argument("--init", default=None, help="override init (relative to the config)")
    p.add_argument("--install", type=Path, default=None, help="copy the final weights here")
    p.add_argument(
        "--candidates",
        nargs="+",
        default=None,
        help="override candidates: one folder per data folder (relative to the config)",
    )

    p = _command(
        sub,
        "mine",
        _cmd_mine,
        help="the detector's candidates on datagen shards, with exact collision labels",
    )
    p.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    p.add_argument("--data", type=Path, required=True, help="datagen shard folder")
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument("--max-scenes", type=_count, default=None)
    p.add_argument("--workers", type=_count, default=1, help="processes (one thread each)")
    p.add_argument(
        "--housing",
        action="store_true",
        help="also label the palm housing of every pair (what an NCD of the body region needs)",
    )

    p = _command(
        sub,
        "eval-ncd",
        _cmd_eval_ncd,
        help="NCD vs the exact collision labels on held-out shards",
    )
    p.add_argument(
        "--split",
        action="append",
        required=True,
        metavar="NAME=DIR",
        help="a split name and its shard folder (repeatable), e.g. seen=data/rrt-test-seen",
    )
    p.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument("--max-scenes", type=_count, default=None)
    p.add_argument(
        "--no-candidates",
        action="store_true",
        help="skip the detector-candidate evaluation (it rebuilds each scene)",
    )

    p = _command(sub, "plot-ncd", _cmd_plot_ncd, help="pictures like the paper's Figs. 4-6")
    p.add_argument("--data", type=Path, required=True, help="held-out shard folder")
    p.add_argument("--index", type=_natural, default=0, help="scene index in the folder")
    p.add_argument("--report", type=Path, default=None, help="a bench report.json (Fig. 6)")
    p.add_argument("--weights", type=Path, default=None)
    p.add_argument("--out", type=_out_dir, required=True)


def _cmd_datagen(args: argparse.Namespace) -> int:
    from ncd_bench.config import load_task
    from ncd_bench.datagen import DatagenConfig, generate_dataset, split_task

    try:
        manifest_path = generate_dataset(
            split_task(load_task(args.task), args.split),
            args.scenes,
            args.out,
            workers=args.workers,
            resume=not args.no_resume,
            backend=args.backend,
            cfg=DatagenConfig(physics_trials=args.physics_trials),
        )
    except ValueError as exc:
        raise NcdBenchError(str(exc)) from None
    m = json.loads(manifest_path.read_text())
    print(f"{m['totals']['scenes']} shards, {len(m['failed'])} failed scenes -> {manifest_path}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import shutil

    from ncd_bench.models.train import load_train_config, train

    cfg, base = load_train_config(
        args.config,
        epochs=args.epochs,
        data=_one_or_list(args.data),
        out=args.out,
        max_minutes=args.max_minutes,
        init=args.init,
        candidates=_one_or_list(args.candidates),
    )
    final = train(cfg, base, resume=args.resume)
    print(f"weights -> {final}")
    if args.install is not None:
        args.install.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(final, args.install)
        print(f"installed -> {args.install}")
    return 0


def _one_or_list(values: list[str] | None) -> str | list[str] | None:
    """A repeatable option as the config key takes it: one value, or a list of several."""
    if values is None or len(values) != 1:
        return values
    return values[0]


def _cmd_mine(args: argparse.Namespace) -> int:
    from ncd_bench.models.mining import MiningConfig, mine_candidates
    from ncd_bench.models.policy import default_weights

    mined = mine_candidates(
        args.weights or default_weights(),
        args.data,
        args.out,
        MiningConfig(housing=args.housing),
        max_scenes=args.max_scenes,
        workers=args.workers,
    )
    n = sum(s["candidates"] for s in mined["scenes"].values())
    c = sum(s["colliding"] for s in mined["scenes"].values())
    print(f"{len(mined['scenes'])} scenes, {n} candidates ({c} colliding) -> {args.out}")
    return 0


def _cmd_eval_ncd(args: argparse.Namespace) -> int:
    from ncd_bench.models.evaluate import evaluate_ncd
    from ncd_bench.models.network import load_model
    from ncd_bench.models.policy import default_weights

    splits: dict[str, Path] = {}
    for item in args.split:
        name, sep, folder = item.partition("=")
        if not sep or not name or not folder:
            raise NcdBenchError(f"--split wants NAME=DIR, got '{item}'")
        if name in splits:
            raise NcdBenchError(f"--split {name} given twice ({splits[name]}, {folder})")
        splits[name] = Path(folder)
    model, _ = load_model(args.weights or default_weights())
    evaluate_ncd(
        model, splits, args.out, max_scenes=args.max_scenes, candidates=not args.no_candidates
    )
    print((args.out / "ncd_eval.md").read_text())
    return 0


def _cmd_plot_ncd(args: argparse.Namespace) -> int:
    from ncd_bench.datagen import load_shard, shard_collision_points
    from ncd_bench.models import figures
    from ncd_bench.models.network import load_model
    from ncd_bench.models.policy import default_weights

    shard = args.data / f"scene_{args.index:05d}.npz"
    if not shard.is_file():
        raise NcdBenchError(f"no shard {shard} (--data DIR --index N: a datagen folder's scene)")
    if args.report is not None and not args.report.is_file():
        raise NcdBenchError(f"--report: no file {args.report} (a bench report.json)")
    model, _ = load_model(args.weights or default_weights())
    args.out.mkdir(parents=True, exist_ok=True)
    arrays = load_shard(shard)
    summary: dict = {"scene": args.index, "data": str(args.data)}
    summary["fig4"] = figures.score_maps(model, arrays, args.out / "fig4_scores.png")
    truth = shard_collision_points(args.data, args.index)
    summary["fig5_top20_collision_fraction"] = figures.collision_panels(
        model, arrays, truth, args.out / "fig5_collisions.png"
    )
    if args.report is not None:
        summary["fig6"] = figures.collision_rate_figure(
            args.report, args.out / "fig6_collision_rates.png"
        )
    (args.out / "figures.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return 0


# --- argument types: bad values fail in argparse, with the flag's name (exit status 2) ---------


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def _bounded(
    parse: Callable[[str], Any], low: float, *, strict: bool = False, high: float | None = None
) -> Callable[[str], Any]:
    """An argparse type: ``parse``, then ``low <= value`` (``<`` when ``strict``) ``<= high``."""

    def check(text: str) -> Any:
        value = parse(text)
        if value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {low}, got {text}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be within [{low}, {high}], got {text}")
        return value

    return check


_count = _bounded(_integer, 1)
_natural = _bounded(_integer, 0)
_nonnegative = _bounded(_number, 0.0)
_positive = _bounded(_number, 0.0, strict=True)
_fraction = _bounded(_number, 0.0, high=1.0)


def _out_dir(text: str) -> Path:
    """An output folder: it may exist, but not as a file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} exists and is not a folder")
    return path


def _out_file(text: str) -> Path:
    """An output file: it may exist, but not as a folder."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(
            f"{path} is a folder; name the file, e.g. {path}/scene.xml"
        )
    return path


if __name__ == "__main__":
    raise SystemExit(main())
