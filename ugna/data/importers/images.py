"""An unposed folder of images, posed by pycolmap incremental SfM, then imported like COLMAP.

All image files under SRC (recursively, hidden ones skipped) are decoded strictly first and must
share one size (one camera, ``--sfm-camera`` SIMPLE_RADIAL or PINHOLE, is estimated for all of
them). SIFT on the CPU, exhaustive matching up to `EXHAUSTIVE_MAX` images, sequential (file-name
order) beyond; the largest reconstruction is kept. Unregistered images are skipped and listed
in the report. The SfM work folder is temporary; SRC is never written to. SfM has no metric
scale: thresholds default to "auto". Defaults: split ``train``, session ``session0``.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from ugna.data.importers import colmap
from ugna.data.importers.common import ImportOptions, ParsedDataset, list_images, resolve_image
from ugna.data.imageio import IMAGE_SUFFIXES, read_image
from ugna.errors import DataError

DESCRIPTION = "folder of unposed images, posed by pycolmap incremental SfM"
EXHAUSTIVE_MAX = 200  # more images than this: sequential matching


def parse(src: Path, options: ImportOptions) -> ParsedDataset:
    if not src.is_dir():
        raise DataError(src, "expected a folder of images")
    names = list_images(src, recursive=True)
    if not names:
        raise DataError(src, f"no images here (looked for {', '.join(IMAGE_SUFFIXES)})")
    _check_images(src, names)
    with tempfile.TemporaryDirectory(prefix="ugna-sfm-") as work:
        rec = run_sfm(src, names, Path(work), options)
        parsed = colmap.from_reconstruction(rec, src, None, label=src)
    registered = {f.name for f in parsed.frames}
    listed = registered | {name for name, _ in parsed.skipped}
    parsed.skipped += [(n, "not registered by SfM") for n in names if n not in listed]
    parsed.notes.append(f"SfM registered {len(registered)} of {len(names)} images "
                        f"({options.sfm_camera} camera)")
    return parsed


def _check_images(src: Path, names: list[str]) -> None:
    """Every image decodes and all share the first one's size."""
    first = None
    for rel in names:
        name, path = resolve_image(src, rel, src, rel)
        h, w = read_image(path, name).shape[:2]
        first = first or (name, w, h)
        if (w, h) != first[1:]:
            raise DataError(path, f"image is {w}x{h} but {first[0]} is {first[1]}x{first[2]}; "
                                  "SfM here estimates one camera for all images")


def run_sfm(src: Path, names: list[str], work: Path, options: ImportOptions):
    """Extract, match, map; the largest `pycolmap.Reconstruction`."""
    import pycolmap

    level, pycolmap.logging.minloglevel = pycolmap.logging.minloglevel, 2
    try:
        db = work / "database.db"
        _extract(pycolmap, db, src, names, options)
        _match(pycolmap, db, len(names), options)
        mapping = pycolmap.IncrementalPipelineOptions()
        mapping.num_threads, mapping.random_seed = options.threads, options.seed
        (work / "sparse").mkdir()
        models = pycolmap.incremental_mapping(db, src, work / "sparse", options=mapping)
    finally:
        pycolmap.logging.minloglevel = level
    if not models:
        raise DataError(src, f"SfM could not register any of the {len(names)} images "
                             "(too little overlap or texture?)")
    return max(models.values(), key=lambda r: r.num_reg_images())


def _extract(pycolmap, db: Path, src: Path, names: list[str], options: ImportOptions) -> None:
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.sfm_camera
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.threads
    extraction.sift.max_num_features = options.sfm_max_features
    pycolmap.extract_features(db, src, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)


def _match(pycolmap, db: Path, count: int, options: ImportOptions) -> None:
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.threads
    match = pycolmap.match_exhaustive if count <= EXHAUSTIVE_MAX else pycolmap.match_sequential
    match(db, matching_options=matching, device=pycolmap.Device.cpu)
