"""`ugna …`: the command line. Thin: parses arguments, calls library functions, prints results.

Every sub-command imports what it needs lazily, so `ugna --help` is instant.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ugna import __version__
from ugna.errors import UgnaError


def _cmd_synth(args: argparse.Namespace) -> None:
    from ugna.data.info import dataset_summary, format_summary
    from ugna.data.synth import generate_world

    overrides = _parse_overrides(args.set)
    store = generate_world(Path(args.out), preset=args.preset, seed=args.seed, force=args.force,
                           overrides=overrides, progress=not args.quiet)
    print(format_summary(dataset_summary(store)))


def _parse_overrides(items: list[str]) -> dict:
    import yaml

    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UgnaError(f"--set expects KEY=VALUE, got {item!r}")
        out[key.strip()] = yaml.safe_load(value)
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


def _add_data_commands(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="create, import and inspect datasets (frame stores)")
    dsub = data.add_subparsers(dest="data_command", required=True, metavar="{synth,import,info}")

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
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ugna", description="Uncertainty-guided view synthesis for visual place recognition.")
    parser.add_argument("--version", action="version", version=f"ugna {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_data_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except UgnaError as e:
        print(f"ugna: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ugna: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
