"""`ugna …`: the command line. Thin: parses arguments, calls library functions, prints results.

Every sub-command imports what it needs lazily, so `ugna --help` is instant.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from functools import partial
from pathlib import Path

from ugna import __version__
from ugna.devices import add_device_argument
from ugna.errors import UgnaError


def _cmd_synth(args: argparse.Namespace) -> None:
    from ugna.data.info import dataset_summary, format_summary
    from ugna.data.synth import generate_world

    overrides = parse_overrides(args.set)
    store = generate_world(Path(args.out), preset=args.preset, seed=args.seed, force=args.force,
                           overrides=overrides, progress=not args.quiet)
    print(format_summary(dataset_summary(store)))


def parse_overrides(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items -> {KEY: YAML-parsed VALUE} (one clear error for a malformed item)."""
    import yaml

    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UgnaError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as e:
            raise UgnaError(f"--set {item!r}: the value is not valid YAML "
                            f"({getattr(e, 'problem', None) or type(e).__name__})") from None
    return out


def _cmd_import(args: argparse.Namespace) -> None:
    from ugna.data.importers import import_dataset, options_from_args

    report = import_dataset(args.format, args.src, args.dst, options_from_args(args))
    print(report.summary())


def _cmd_info(args: argparse.Namespace) -> None:
    from ugna.data.info import dataset_summary, format_summary, plot_trajectories
    from ugna.data.store import FrameStore

    with FrameStore.open(args.data) as store:
        summary = dataset_summary(store)
        print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
        if args.plot:
            print(f"trajectory plot: {plot_trajectories(store, args.plot)}")


def _command_group(sub: argparse._SubParsersAction, name: str,
                   help_text: str) -> argparse._SubParsersAction:
    """`ugna NAME SUB ...`: a command whose sub-commands are added to what this returns."""
    group = sub.add_parser(name, help=help_text)
    return group.add_subparsers(dest=f"{name}_command", required=True, metavar="COMMAND")


def _add_data_commands(sub: argparse._SubParsersAction) -> None:
    dsub = _command_group(sub, "data", "create, import and inspect datasets (frame stores)")

    p = dsub.add_parser("synth", help="generate the embedded synthetic world",
                        description="Generate the seeded, procedurally textured street world "
                                    "(several scenes and sessions, train/val/test with database "
                                    "and query roles, meshes kept for the oracle renderer).")
    p.add_argument("out", help="output dataset directory (must not exist unless --force)")
    p.add_argument("--preset", default="default", help="world size preset from configs/world/ "
                   "(tiny | default | large; default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one WorldConfig field, e.g. --set n_scenes=3 (repeatable)")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    _end_command(p, _cmd_synth)

    p = dsub.add_parser("import", help="import a posed capture into a frame store",
                        description="Import FORMAT from SRC into a new frame store DST. Everything "
                                    "is validated first; nothing half-imported is left behind.")
    p.add_argument("format", help="cambridge | nerfstudio | llff | colmap | images")
    p.add_argument("src", help="source dataset folder (or file, for nerfstudio's transforms.json)")
    p.add_argument("dst", help="destination dataset directory")
    from ugna.data.importers import add_import_arguments

    add_import_arguments(p)
    p.set_defaults(func=_cmd_import)

    p = dsub.add_parser("info", help="summarise a frame store",
                        description="Frames per split/role/session, image sizes, spatial extent "
                                    "and positives per query under the dataset's thresholds.")
    p.add_argument("data", help="dataset directory")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", metavar="PNG", help="also write a top-down trajectory plot")
    p.set_defaults(func=_cmd_info)


def _cmd_renderers(args: argparse.Namespace) -> None:
    """One row per registered backend; below an available one, the lines of its optional
    ``listing_notes()`` classmethod (e.g. the NeRFs' precision on this machine), which must
    stay cheap: no torch, no measuring."""
    from ugna.render import availability, get_renderer, renderer_names

    names = renderer_names()
    if not names:
        raise UgnaError("no renderers registered (reinstall with tools/setup.sh)")
    print(f"{'name':<10} {'available':<10} {'depth':<6} {'appear.':<8} {'conf.':<6} description")
    for name in names:
        try:
            cls = get_renderer(name)
        except Exception as e:  # a broken third-party plugin must not hide the others
            print(f"{name:<10} {'no':<10} {'':<6} {'':<8} {'':<6} failed to load: {e}")
            continue
        ok, why = availability(cls)
        sp = cls.spec
        print(f"{name:<10} {'yes' if ok else 'no':<10} {'yes' if sp.depth else 'no':<6} "
              f"{'yes' if sp.appearance else 'no':<8} {'yes' if sp.confidence else 'no':<6} "
              f"{sp.description}")
        if not ok:
            print(f"{'':<10} -> {why}")
            continue
        try:
            notes = getattr(cls, "listing_notes", list)()
        except Exception as e:  # e.g. a bad environment variable: said, and the list goes on
            notes = [f"-> {' '.join(str(e).split())}"]
        for line in notes:
            print(f"{'':<10} {line}")


def _cmd_fit(args: argparse.Namespace) -> None:
    from ugna.data.store import FrameStore
    from ugna.render import fit_or_load, fitted_info

    with FrameStore.open(args.data) as store:
        _, seconds = fit_or_load(args.renderer, store, Path(args.out), args.preset, refit=True,
                                 progress=not args.quiet, overrides=parse_overrides(args.set),
                                 device=args.device)
    print(f"fitted {args.renderer} ({args.preset}) on {args.data} in {seconds:.1f} s -> {args.out}")
    precision = (fitted_info(Path(args.out)) or {}).get("details", {}).get("precision")
    if precision:  # a backend that chooses its arithmetic says which (renderer.json: details)
        where = (f", {precision['cpu']}, threads {precision['threads']}"
                 if precision.get("cpu") else "")
        print(f"precision: render {precision['render']}, train {precision['train']} "
              f"({precision['source']}{where})")


def _cmd_render(args: argparse.Namespace) -> None:
    from ugna.render_eval import render_to_pngs

    n = render_to_pngs(Path(args.renderer_dir), Path(args.out), cameras=args.cameras,
                       data=args.data, split=args.split, depth=args.depth,
                       progress=not args.quiet, device=args.device)
    print(f"wrote {n} renders to {args.out}")


def _cmd_psnr(args: argparse.Namespace) -> None:
    from ugna.render_eval import EvalOptions, evaluate_renderers, floor_warnings
    from ugna.report.tables import markdown_table

    names = [n.strip() for n in args.renderers.split(",") if n.strip()]
    opts = EvalOptions(split=args.split, max_frames=args.max_frames, preset=args.preset,
                       refit=args.refit, device=args.device, appearance=args.appearance)
    rows, skipped = evaluate_renderers(names, Path(args.data), Path(args.out), opts,
                                       progress=not args.quiet)
    for line in floor_warnings(rows):
        print(line, file=sys.stderr)
    print(markdown_table(rows))
    for name, why in skipped.items():
        print(f"{name}: not evaluated: {why}", file=sys.stderr)
    print(f"report: {Path(args.out) / 'report.md'}")


GL_IGNORES = "(OpenGL and numpy backends ignore it)"
"""What a renderer command's --device does not reach."""


def _end_command(p: argparse.ArgumentParser, func, device: str | None = None) -> None:
    """A command's last options: ``--device`` (`device` says what runs there; None: no torch
    outside a run's own config) and ``--quiet`` (no progress bars); `func` runs it."""
    if device is not None:
        add_device_argument(p, device)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=func)


def _add_render_commands(sub: argparse._SubParsersAction) -> None:
    from ugna.render import EVAL_APPEARANCES

    p = sub.add_parser("renderers", help="list the synthesis backends and whether they run here")
    p.set_defaults(func=_cmd_renderers)

    p = sub.add_parser("fit", help="fit a renderer on a dataset's real train frames and save it",
                       epilog="Environment: UGNA_PRECISION=fp32|bf16|auto forces the arithmetic "
                              "of the NeRFs' MLPs (nerf-o, nerf-h) over their config's "
                              "`precision`; auto measures fp32 against bf16 once per machine and "
                              "network, for rendering and training, and caches the answer in "
                              "$UGNA_CACHE (else ~/.cache/ugna). The choice is printed after the "
                              "fit and kept in OUT/renderer.json (details.precision).")
    p.add_argument("out", help="renderer directory to write")
    p.add_argument("--renderer", required=True, help="backend name (see `ugna renderers`)")
    p.add_argument("--data", required=True, help="dataset directory (frame store)")
    p.add_argument("--preset", default="default",
                   help="renderer preset from configs/renderers/<name>.yaml (default: %(default)s)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one field of the renderer's config after the preset, e.g. "
                        "--set inpaint_empty=false (repeatable; fields: backends/<name> config)")
    _end_command(p, _cmd_fit, device=f"to fit on {GL_IGNORES}")

    p = sub.add_parser("render", help="render poses with a fitted renderer to PNG files")
    p.add_argument("renderer_dir", help="directory written by `ugna fit`")
    p.add_argument("out", help="output folder for the PNGs")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--cameras", metavar="JSON", help="a JSON list of cameras "
                     "({c2w (4x4, OpenCV axes), intrinsics [fx,fy,cx,cy], width, height})")
    src.add_argument("--data", help="render the real frames of --split of this dataset")
    p.add_argument("--split", default="test", help="split to render with --data (default: %(default)s)")
    p.add_argument("--depth", action="store_true", help="also write depth as 16-bit PNG (mm)")
    _end_command(p, _cmd_render, device=f"to render on {GL_IGNORES}")

    p = sub.add_parser("psnr", help="compare renderers on a dataset's held-out frames",
                       description="Fit (or load) each renderer on the real train frames, render "
                                   "the held-out frames and write report.md, report.json and "
                                   "sheet.png (ground truth beside each backend). With the "
                                   "oracle, rows 'oracle, S lighting' add the true geometry under "
                                   "each training session's lighting (the ceiling of a renderer "
                                   "that cannot see the held-out lighting). A renderer that "
                                   "cannot run on the data is listed as not evaluated, with why; "
                                   "one below the flat or the nearest-training-image baseline "
                                   "gets a warning on the report's first lines.")
    p.add_argument("out", help="report directory (fitted renderers are kept in OUT/<name>)")
    p.add_argument("--renderers", required=True, help="comma-separated backend names")
    p.add_argument("--data", required=True, help="dataset directory (frame store)")
    p.add_argument("--preset", default="default", help="renderer preset (default: %(default)s)")
    p.add_argument("--split", default="test", help="held-out split (default: %(default)s)")
    p.add_argument("--max-frames", type=int, default=24,
                   help="at most this many held-out frames, evenly spread; 0 = all (default: %(default)s)")
    p.add_argument("--refit", action="store_true", help="fit again even if OUT/<name> has a fit")
    p.add_argument("--appearance", default="own", choices=EVAL_APPEARANCES,
                   help="what each held-out view is rendered with: own = its image and session "
                        "(as NeRF-W / DFNet evaluate), session = the nearest other real frame "
                        "of its session (the lighting without its pixels), none (default: "
                        "%(default)s)")
    _end_command(p, _cmd_psnr, device=f"to fit and render on {GL_IGNORES}")


# -- VPR training and evaluation ---------------------------------------------------------------

_CONFIG_OPTIONS: dict[str, str] = {}
"""`ugna train`'s options that set one RunConfig field: argparse dest -> dotted key. Filled by
`_config_option` as the parser is built: the option's declaration is the only list."""


def _config_field(key: str):
    """(owning config class, its default instance, field name) of a dotted RunConfig key."""
    import dataclasses

    from ugna.run.config import RunConfig

    obj, cls = RunConfig(), RunConfig
    *parents, name = key.split(".")
    for part in parents:
        obj = getattr(obj, part)
        cls = type(obj)
    if name not in {f.name for f in dataclasses.fields(cls)}:
        raise KeyError(f"no RunConfig field {key!r}")
    return cls, obj, name


def _field_help(key: str, field: tuple | None = None) -> str:
    """The docstring, range and default of a dotted RunConfig field, for --help (`field`:
    its `_config_field`, when the caller has it)."""
    from ugna.presets import field_docs, field_range

    cls, obj, name = field or _config_field(key)
    default = getattr(obj, name)
    if isinstance(default, tuple):
        default = " ".join(map(str, default))
    doc = field_docs(cls).get(name, "").rstrip(".").replace("%", "%%")  # argparse formats help
    shown = default if default not in ("", None) else "none"
    rng = field_range(cls, name)
    return f"{doc} ({f'{rng}; ' if rng else ''}default before presets: {shown})"


def _config_option(p: argparse.ArgumentParser, flag: str, key: str, **kwargs) -> None:
    """Add `flag` setting RunConfig field `key`: its help (docstring, range, default) and,
    unless given, its argparse type from the field's type (int, float, str, bool as --x/--no-x,
    a fixed-length tuple as that many values, a Literal's values as the choices)."""
    import types
    import typing

    field = _config_field(key)
    cls, _, name = field
    hint = typing.get_type_hints(cls)[name]
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if not {"type", "action", "choices"} & set(kwargs):
        if hint is bool:
            kwargs.update(action=argparse.BooleanOptionalAction, default=None)
        elif origin is typing.Literal:
            kwargs["choices"] = args
        elif origin is tuple:
            kwargs.update(type=args[0], nargs=len(args))
        elif hint in (int, float):
            kwargs["type"] = hint
    help_text = _field_help(key, field) + kwargs.pop("help_suffix", "")
    action = p.add_argument(flag, help=help_text, **kwargs)
    _CONFIG_OPTIONS[action.dest] = key


def _nested(flat: dict) -> dict:
    """{'train.epochs': 3} -> {'train': {'epochs': 3}}."""
    out: dict = {}
    for key, value in flat.items():
        *parents, name = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[name] = value
    return out


def _train_overrides(args: argparse.Namespace) -> dict:
    flat = {key: getattr(args, dest) for dest, key in _CONFIG_OPTIONS.items()
            if getattr(args, dest) is not None}
    flat.update(parse_overrides(args.set))
    return _nested(flat)


def _train_world(args: argparse.Namespace):
    """This process's rank when torchrun started it (RANK / WORLD_SIZE / LOCAL_RANK), else a
    lone process; --nproc and torchrun exclude each other."""
    from ugna.distributed import World

    world = World.from_env()
    if world.distributed and args.nproc is not None:
        raise UgnaError(f"--nproc {args.nproc} under torchrun (WORLD_SIZE={world.size}): "
                        "torchrun starts the processes; drop --nproc")
    return world


def _cmd_train(args: argparse.Namespace) -> None:
    from ugna.run.pipeline import check_resume_args, resume, train
    from ugna.run.config import RunConfig, resolve_config
    from ugna.vpr.evaluate import format_recall

    world = _train_world(args)
    if args.resume:
        check_resume_args([f"--{o.replace('_', '-')}"
                           for o in (*_CONFIG_OPTIONS, "backbone", "out", "set")
                           if getattr(args, o) is not None]
                          + (["--size"] if args.size != "default" else [])
                          + (["--preset"] if args.preset != "default" else []))
        result = resume(args.resume, progress=not args.quiet, nproc=args.nproc, world=world)
        if world.is_main:
            print(format_recall(result))
            print(f"run directory: {args.resume}")
        return
    network = args.backbone or RunConfig().model.network
    cfg = resolve_config(network, args.size, args.preset, _train_overrides(args))
    out = Path(args.out or f"runs/{network}-{cfg.paradigm}-{cfg.organisation()}-seed{cfg.seed}")
    result = train(cfg, out, progress=not args.quiet, nproc=args.nproc or 1, world=world)
    if world.is_main:
        print(format_recall(result))
        print(f"run directory: {out} (report: {out / 'report.md'})")


def _cmd_eval(args: argparse.Namespace) -> None:
    from ugna.run.evaluate import evaluate_run
    from ugna.vpr.evaluate import format_recall

    result = evaluate_run(args.run_dir, split=args.split, checkpoint=args.checkpoint,
                          data=args.data, progress=not args.quiet, device=args.device)
    print(format_recall(result))
    print(f"wrote {Path(args.run_dir) / f'eval-{args.split}.json'} and "
          f"{Path(args.run_dir) / f'recall-{args.split}.png'}")


def _add_vpr_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a VPR network (triplets, hard-negative mining)",
                       description="Train a VPR network with a training paradigm and write a run "
                                   "directory: config.yaml, metrics.jsonl/.csv, checkpoints/, "
                                   "eval-test.json and recall-test.png. Resolution order: "
                                   "dataclass defaults < --size < --preset < options.")
    from ugna.presets import component_presets, list_presets
    from ugna.registry import LazyChoices
    from ugna.synthesis.config import AUTO_ORGANISATION

    def paradigms():
        from ugna.synthesis.paradigms import PARADIGMS
        return PARADIGMS.names()

    def organisations():
        from ugna.synthesis.organisation import ORGANISATIONS
        return [AUTO_ORGANISATION, *ORGANISATIONS.names()]

    def selections():
        from ugna.synthesis.selection import SELECTIONS
        return SELECTIONS.names()

    def networks():
        from ugna.vpr.aggregators import AGGREGATORS
        return AGGREGATORS.names()

    opt = partial(_config_option, p)
    opt("--paradigm", "paradigm", choices=LazyChoices(paradigms), metavar="NAME",
        help_suffix="; one of %(choices)s")
    opt("--renderer", "synthesis.renderer")
    opt("--renderer-preset", "synthesis.renderer_preset")
    opt("--renderer-dir", "synthesis.renderer_dir", metavar="DIR")
    opt("--organisation", "synthesis.organisation", choices=LazyChoices(organisations),
        metavar="NAME")
    opt("--M", "synthesis.M")
    opt("--K", "synthesis.K")
    opt("--failures", "synthesis.failures")
    opt("--selection", "synthesis.selection", choices=LazyChoices(selections), metavar="MODE")
    opt("--confidence-weight", "synthesis.confidence_weight", metavar="W")
    opt("--retain", "synthesis.retain")
    opt("--ue-epoch", "synthesis.ue_epoch")
    p.add_argument("--backbone", choices=LazyChoices(networks), metavar="NETWORK",
                   help=_field_help("model.network") + "; one of %(choices)s; also picks the "
                        "network's preset file for --size")
    opt("--data", "data")
    p.add_argument("--out", help="run directory to create "
                   "(default: runs/NETWORK-PARADIGM-ORGANISATION-seedSEED)")
    sizes = sorted({n for net in list_presets("vpr") for n in component_presets("vpr", net)})
    p.add_argument("--size", default="default", help="network preset from "
                   f"configs/vpr/NETWORK.yaml: {' | '.join(sizes)} (default: %(default)s)")
    p.add_argument("--preset", default="default", help="run preset from configs/runs/: "
                   f"{' | '.join(list_presets('runs'))} (quick: a smaller, faster version of the "
                   "run; default: %(default)s)")
    opt("--epochs", "train.epochs")
    opt("--seed", "seed")
    opt("--lr", "train.lr")
    opt("--batch-queries", "train.batch_queries")
    opt("--image-size", "model.image_size", metavar=("H", "W"))
    opt("--trunk", "model.trunk.arch")
    opt("--weights", "model.trunk.weights", metavar="PATH")
    opt("--train-from", "model.trunk.train_from")
    opt("--threads", "train.num_threads")
    opt("--device", "train.device")
    p.add_argument("--nproc", type=_positive_int, metavar="N",
                   help="train with N processes on this machine (torch DistributedDataParallel: "
                        "gloo on the CPU, NCCL with one GPU per process on CUDA); "
                        "train.batch_queries stays the batch of one step over all of them, and "
                        "each process runs train.rank_threads threads (0 = cores / N). With "
                        "--resume: default the number the run last ran with; otherwise 1. "
                        "Several machines: torchrun --nnodes M --nproc-per-node N -m ugna train "
                        "... (without --nproc; see the README)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override any RunConfig field by its dotted name, e.g. "
                        "--set train.patience=5 (repeatable)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a killed run exactly where its "
                   "last checkpoint stopped (its saved config is used)")
    _end_command(p, _cmd_train)

    p = sub.add_parser("eval", help="Recall@N of a trained VPR run",
                       description="Embed the database and queries of a split separately, rank "
                                   "by exact L2 (faiss), and report Recall@1/5/10/20 with the "
                                   "positive thresholds; writes RUN_DIR/eval-SPLIT.json and "
                                   "RUN_DIR/recall-SPLIT.png.")
    p.add_argument("run_dir", help="run directory written by `ugna train`")
    p.add_argument("--split", default="test", help="split to evaluate (default: %(default)s)")
    p.add_argument("--checkpoint", default="best", choices=("best", "last"),
                   help="which checkpoint (default: %(default)s)")
    p.add_argument("--data", help="dataset directory instead of the one saved in the run")
    _end_command(p, _cmd_eval, device="to embed on, whatever device trained the run")


def _cmd_ue_train(args: argparse.Namespace) -> None:
    from ugna.data.store import FrameStore
    from ugna.ue import resolve_ue_config, train_ue
    from ugna.vpr.checkpoint import checkpoint_path, load_checkpoint
    from ugna.run.config import load_run_config
    from ugna.vpr.data import ImageCache
    from ugna.vpr.model import build_model
    from ugna.run.loop import set_determinism
    from ugna.devices import resolve_device

    run = Path(args.run)
    cfg = load_run_config(run)
    ue_cfg = resolve_ue_config(args.size, parse_overrides(args.set))
    device = resolve_device(args.device)
    set_determinism(cfg.seed, cfg.train.num_threads, device)
    model = build_model(cfg.model, load_weights=False, device=device)
    model.load_state_dict(load_checkpoint(checkpoint_path(run, args.checkpoint))["model"])
    out = Path(args.out or run / "ue")
    with FrameStore.open(args.data or cfg.data) as store:
        ue = train_ue(model, store, store.frames(split="train", synthetic=False), ue_cfg, out,
                      ImageCache(store, tuple(cfg.model.image_size)), progress=not args.quiet)
    print(f"UE network in {out}: {json.dumps(ue.stats)}")


def _add_ue_commands(sub: argparse._SubParsersAction) -> None:
    usub = _command_group(sub, "ue", "the uncertainty-estimation network")
    p = usub.add_parser("train", help="train the UE network against a run's frozen VPR network",
                        description="Self-supervised UE training (paper III-B): every real "
                                    "training frame is a target, its N nearest other real frames "
                                    "the references, the label the frozen VPR descriptor. "
                                    "`ugna train` does this itself (after synthesis.ue_epoch); "
                                    "this command trains one for an existing run. Cached: an "
                                    "OUT holding the same finished training is loaded, a killed "
                                    "one resumed.")
    p.add_argument("run", help="run directory written by `ugna train` (its VPR network)")
    p.add_argument("--checkpoint", default="best", choices=("best", "last"),
                   help="which VPR checkpoint (default: %(default)s)")
    p.add_argument("--data", help="dataset directory instead of the one saved in the run")
    p.add_argument("--out", help="UE directory (default: RUN/ue)")
    p.add_argument("--size", default="default", help="UE preset from configs/ue/: default | "
                   "quick (default: %(default)s)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a UEConfig field, e.g. --set epochs=5 (repeatable)")
    _end_command(p, _cmd_ue_train,
                 device="to train on (the UE runs where the frozen VPR network does)")


def _cmd_experiment(args: argparse.Namespace) -> None:
    from ugna.run.experiment import run_experiment

    run_experiment(args.spec, args.out, seeds=args.seeds, only=args.only, data=args.data,
                   renderer=args.renderer, progress=not args.quiet, jobs=args.jobs,
                   device=args.device)
    print((Path(args.out) / "table.md").read_text())


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def _add_experiment_command(sub: argparse._SubParsersAction) -> None:
    from ugna.presets import list_presets

    p = sub.add_parser("experiment", help="run a grid of training runs (rows x seeds) and "
                       "write its table",
                       description="Run every row x seed of an experiment spec (a shipped "
                                   "one by name, or a YAML file) into OUT/ROW/seedK (finished runs are "
                                   "reused, killed ones resumed) and write OUT/table.md/.json/"
                                   ".csv and recall.png: test Recall@1/5, mean +- std over seeds, "
                                   "the views' PSNR / sharpness against the oracle, fit s and "
                                   "render ms of rows that synthesise, and the spec's paired "
                                   "comparisons with 95% bootstrap intervals over seeds + test "
                                   "queries and over test queries only (comparisons.json); "
                                   "OUT/spec.json records the spec for `ugna report OUT`.")
    p.add_argument("spec", help="experiment spec: a shipped name "
                   f"({', '.join(list_presets('experiments'))}; configs/experiments/) or the path "
                   "of a YAML file")
    p.add_argument("--out", required=True, help="experiment directory (created or continued)")
    p.add_argument("--seeds", type=int, nargs="+", help="seeds to run (default: the spec's)")
    p.add_argument("--only", nargs="+", metavar="LABEL", help="run only these rows")
    p.add_argument("--data", help="dataset for every run (default: the spec's, else the "
                   "embedded world)")
    p.add_argument("--renderer", help="synthesis renderer of every run (default: the spec's; "
                   "`ugna renderers` lists them)")
    p.add_argument("--device", help="train.device of every new run: auto | cpu | cuda | cuda:N "
                   "(default: the spec's, else auto; a killed run resumes on its saved one)")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="runs at once, each in its own process (>= 1; default: %(default)s). "
                        "Give each run train.num_threads = cores / jobs. Several machines: run "
                        "disjoint --seeds / --only into separate OUT folders, copy the ROW/seedK "
                        "folders into one OUT and run the same command there once more: "
                        "finished runs are read, not redone, and the table is written")
    _end_command(p, _cmd_experiment)


def _cmd_report(args: argparse.Namespace) -> None:
    from ugna.run.report import write_report

    if args.out is None and len(args.experiments) > 1:
        raise UgnaError("several experiment folders: name the report folder with --out")
    out = Path(args.out) if args.out else Path(args.experiments[0]) / "report"
    path = write_report([Path(d) for d in args.experiments], out, data=args.data,
                        progress=not args.quiet)
    print(f"report: {path} (and report.md, the CSVs and PNGs in {out})")


def _add_report_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the paper's tables and figures from experiment folders",
                       description="Write report.html (self-contained), report.md, a CSV per "
                                   "table and PNG figures for one or several `ugna experiment` "
                                   "folders: each experiment's table in the paper's layout (mean "
                                   "+- std, n seeds, best bold, second underlined, thresholds "
                                   "and dataset sizes), its pivot table (rows with group/column: "
                                   "Tables I and V), the paired differences with intervals over "
                                   "seeds + queries and over queries only, the PSNR-to-gain rank "
                                   "correlation where the spec asks for it, and the figures: "
                                   "Recall@N curves, validation curves, a qualitative retrieval "
                                   "sheet, a rendering sheet of every backend and a top-down "
                                   "map of the failing queries and the chosen candidates. Runs "
                                   "not finished yet are left out.")
    p.add_argument("experiments", nargs="+", metavar="EXPERIMENT_DIR",
                   help="`ugna experiment --out` folders")
    p.add_argument("--out", help="report folder (default: EXPERIMENT_DIR/report; required with "
                   "several folders)")
    p.add_argument("--data", help="the runs' dataset, where it has moved since they ran (its "
                   "images make the sheets)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_report)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ugna", description="Uncertainty-guided view synthesis for visual place recognition.")
    parser.add_argument("--version", action="version", version=f"ugna {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_data_commands(sub)
    _add_render_commands(sub)
    _add_vpr_commands(sub)
    _add_ue_commands(sub)
    _add_experiment_command(sub)
    _add_report_command(sub)
    return parser


def _disk_full(e: BaseException) -> bool:
    """Whether `e` says the file system is full (an OSError's errno; SQLite's own message)."""
    import errno
    import sqlite3

    if isinstance(e, OSError):
        return e.errno in (errno.ENOSPC, errno.EDQUOT)
    return isinstance(e, sqlite3.OperationalError) and "disk is full" in str(e)


def main(argv: list[str] | None = None) -> int:
    # Before torch loads OpenMP: idle threads sleep instead of spinning. On a shared 2-core
    # machine spinning threads made 2-thread convolutions ~2.5x slower than 1 thread.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except UgnaError as e:
        print(f"ugna: error: {' '.join(str(e).split())}", file=sys.stderr)  # always one line
        return 2
    except Exception as e:  # a full disk met outside our writers (a manifest, a library's file)
        if not _disk_full(e):
            raise
        from ugna.data.imageio import disk_full_error

        where = getattr(e, "filename", None) or "a file"
        print(f"ugna: error: {' '.join(str(disk_full_error(where)).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ugna: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
