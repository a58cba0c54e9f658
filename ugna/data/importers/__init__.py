"""Dataset importers behind ``ugna data import FORMAT SRC DST``.

Owns: reading each capture format (`IMPORTERS`) into posed frames, validating all of it before
anything is written (poses, paths, names, counts, image headers), assigning split / session /
role (`assign`), and writing a frame store that appears at DST complete or not at all
(`staging`). Does not own: the store format (`ugna.data.store`), pose conventions
(`ugna.cameras`) or the command line (`ugna.cli` calls `add_import_arguments`,
`options_from_args` and `import_dataset`).

Every format module has ``DESCRIPTION`` and ``parse(src, options) -> ParsedDataset``; its
docstring documents its defaults (split, session, thresholds). The default VPR layout is the
same for all formats (`ugna.data.importers.layout`): val and test carved from train where the
format gives none, the database a split's largest session and the queries its other sessions,
or every 2nd frame in name order in a split of one session.
"""
from __future__ import annotations

import argparse
import dataclasses
from datetime import datetime, timezone
from pathlib import Path
from time import perf_counter
from types import ModuleType

from ugna.data.importers import cambridge, colmap, images, llff, nerfstudio, vpr_folder
from ugna.data.importers.assign import assign, parse_rules
from ugna.data.importers.layout import layout_warnings
from ugna.data.importers.common import (SFM_CAMERAS, ImportOptions, ImportReport, ParsedDataset,
                                        SourceFrame, check_frames, field_docs, resolve_thresholds)
from ugna.data.importers.staging import check_destination, staged
from ugna.data.importers.write import check_stored_paths, write_store
from ugna.errors import DataError, UgnaError
from ugna.registry import Registry

__all__ = ["IMPORTERS", "ImportOptions", "ImportReport", "import_dataset", "add_import_arguments",
           "options_from_args"]

IMPORTERS = Registry("dataset format", [
    ("cambridge", cambridge),
    ("nerfstudio", nerfstudio),
    ("llff", llff),
    ("colmap", colmap),
    ("images", images),
    ("vpr-folder", vpr_folder),
])
"""Every dataset format by name -> its module (``DESCRIPTION``, ``parse(src, options)``)."""


def get_importer(fmt: str) -> ModuleType:
    return IMPORTERS.lookup(fmt)


def import_dataset(fmt: str, src: str | Path, dst: str | Path,
                   options: ImportOptions | None = None) -> ImportReport:
    """Import the dataset at `src` (format `fmt`) into a new frame store at `dst`."""
    importer, options = get_importer(fmt), options or ImportOptions()
    parse_rules(options)  # rule syntax errors before any work
    src, dst = _check_paths(Path(src), Path(dst))
    check_destination(dst, options.force)
    t0 = perf_counter()
    parsed: ParsedDataset = importer.parse(src, options)
    check_frames(parsed)
    frames, layout_notes = assign(parsed.frames, options)
    frames = sorted(frames, key=lambda f: f.name)
    check_stored_paths(frames, options.downscale)
    thresholds, notes = resolve_thresholds(frames, parsed.thresholds, options)
    scene = options.scene or (src if src.is_dir() else src.parent).name
    meta = _meta(fmt, src, scene, thresholds, frames, parsed, options)
    t1 = perf_counter()
    with staged(dst, options.force) as tmp:
        write_store(tmp, frames, meta, parsed.arrays, scene, options.downscale)
    seconds = {"parse": t1 - t0, "write": perf_counter() - t1}
    report = _report(fmt, src, dst, frames, thresholds, parsed, layout_notes + notes, seconds)
    report.layout, warnings = _layout(dst)
    report.notes += warnings
    return report


def _layout(dst: Path) -> tuple[str, list[str]]:
    """The written store's table (`ugna data info`'s) and the layout's warnings."""
    from ugna.data.info import dataset_summary, format_summary
    from ugna.data.store import FrameStore

    with FrameStore.open(dst) as store:
        summary = dataset_summary(store)
    return format_summary(summary), layout_warnings(summary["positives"])


def _check_paths(src: Path, dst: Path) -> tuple[Path, Path]:
    src, dst = src.expanduser().absolute(), dst.expanduser().absolute()
    if not src.exists():
        raise DataError(src, "source does not exist")
    root = (src if src.is_dir() else src.parent).resolve()
    real_dst = dst.resolve()
    if real_dst == root or real_dst.is_relative_to(root) or root.is_relative_to(real_dst):
        raise DataError(dst, f"destination must be outside the source {root} and not contain it")
    return src, dst


def _meta(fmt: str, src: Path, scene: str, thresholds: dict, frames: list[SourceFrame],
          parsed: ParsedDataset, options: ImportOptions) -> dict:
    return {
        "format": fmt,
        "source": str(src),
        "imported_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "scene": scene,
        **thresholds,
        "downscale": options.downscale,
        "undistorted": any(f.needs_undistort for f in frames),
        "import_options": dataclasses.asdict(options),
        **parsed.meta,
    }


def _report(fmt, src, dst, frames, thresholds, parsed, notes, seconds) -> ImportReport:
    counts: dict[str, dict[str, int]] = {}
    sessions: dict[str, int] = {}
    for f in frames:
        roles = counts.setdefault(f.split, {"database": 0, "query": 0})
        roles[f.role] += 1
        sessions[f.session] = sessions.get(f.session, 0) + 1
    return ImportReport(fmt, src, dst, len(frames), dict(sorted(counts.items())),
                        dict(sorted(sessions.items())), thresholds,
                        undistorted=sum(f.needs_undistort for f in frames),
                        skipped=list(parsed.skipped), seconds=seconds,
                        notes=list(parsed.notes) + notes)


# -- command line -----------------------------------------------------------------------------
_RULE_HELP = " SELECTOR: every:N[:K] | glob:PATTERN | regex:PATTERN | list:FILE. Repeatable."

_ARGS: dict[str, tuple[str, dict]] = {  # ImportOptions field -> (flag, argparse keywords)
    "scene": ("--scene", dict(metavar="NAME")),
    "split": ("--split", dict(action="append", metavar="SPLIT=SELECTOR")),
    "session": ("--session", dict(action="append", metavar="NAME=SELECTOR")),
    "role": ("--role", dict(action="append", metavar="ROLE=SELECTOR")),
    "downscale": ("--downscale", dict(type=int, metavar="N")),
    "pos_dist": ("--pos-dist", dict(type=float, metavar="DIST")),
    "neg_dist": ("--neg-dist", dict(type=float, metavar="DIST")),
    "pos_angle": ("--pos-angle", dict(type=float, metavar="DEG")),
    "focal": ("--focal", dict(type=float, metavar="PIXELS")),
    "images": ("--images", dict(metavar="DIR")),
    "model": ("--model", dict(metavar="DIR")),
    "sfm_camera": ("--sfm-camera", dict(choices=SFM_CAMERAS)),
    "sfm_max_features": ("--sfm-max-features", dict(type=int, metavar="N")),
    "threads": ("--threads", dict(type=int, metavar="N")),
    "seed": ("--seed", dict(type=int, metavar="N")),
    "force": ("--force", dict(action="store_true")),
}


def add_import_arguments(parser: argparse.ArgumentParser, positionals: bool = False) -> None:
    """Add every `ImportOptions` flag, and the FORMAT SRC DST positionals if `positionals`.

    Flags default to None so that `options_from_args` leaves unset ones to `ImportOptions`.
    ``--seed`` is skipped when the parser already has it (a CLI-wide option).
    """
    if positionals:
        formats = "; ".join(f"{k}: {m.DESCRIPTION}" for k, m in IMPORTERS.items())
        parser.add_argument("format", choices=list(IMPORTERS), metavar="FORMAT",
                            help=f"dataset format, one of {formats}")
        parser.add_argument("src", metavar="SRC", help="the dataset to import (folder or file)")
        parser.add_argument("dst", metavar="DST", help="the frame store to create (a new folder)")
    for name, (flag, kwargs) in _ARGS.items():
        try:
            parser.add_argument(flag, dest=name, help=_help(name), **kwargs)
        except argparse.ArgumentError:
            if flag != "--seed":
                raise


def _help(name: str) -> str:
    doc = field_docs(ImportOptions).get(name, "").replace("%", "%%")  # argparse formats help
    if name in ("split", "session", "role"):
        return doc + _RULE_HELP
    default = {f.name: f.default for f in dataclasses.fields(ImportOptions)}[name]
    if "default" in doc or default is False:
        return doc
    return f"{doc.rstrip('.')} (default: {default})"


def options_from_args(args: argparse.Namespace) -> ImportOptions:
    """`ImportOptions` from parsed arguments; options left unset keep their dataclass default."""
    given = {name: getattr(args, name) for name in _ARGS if getattr(args, name, None) is not None}
    return ImportOptions(**given)
