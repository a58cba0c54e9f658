"""Image files: strict decoding (corrupt bytes are an error, not a grey picture) and atomic writes."""
from __future__ import annotations

import errno
import io
import os
import tempfile
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import BinaryIO, Iterator

import numpy as np
from PIL import Image, UnidentifiedImageError

from ugna.errors import DataError, UgnaError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
TMP_PREFIX = ".tmp-"


CONVERTED_MODES = ("1", "L", "LA", "P", "PA", "RGB", "RGBA", "RGBX", "CMYK", "YCbCr")
"""Pillow modes that `Image.convert("RGB")` turns into 8-bit RGB faithfully (alpha dropped)."""
SIXTEEN_BIT_GREY = ("I;16", "I;16L", "I;16B", "I;16N")
"""16-bit greyscale (PNG, TIFF): scaled to 8 bits (x 255/65535), not clipped at 255."""
REFUSED_MODES = {"I": "32-bit integer", "F": "32-bit floating-point", "LAB": "CIE L*a*b*"}
"""Modes without one meaning as a picture (I, F: the value range is the file's business) or
without a faithful conversion here (LAB: Pillow's is off by up to 19 levels in dark colours)."""


def decode_image(data: bytes, path: str | Path, where=None) -> np.ndarray:
    """Encoded bytes -> uint8 [H, W, 3] RGB. Raises `DataError` naming `path` if undecodable
    or of a pixel mode this function does not convert (it names the mode)."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            return _to_rgb(im, path, where)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise DataError(path, f"image cannot be decoded ({e})", where) from None


def _to_rgb(im: Image.Image, path: str | Path, where) -> np.ndarray:
    if im.mode in CONVERTED_MODES:
        return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    if im.mode in SIXTEEN_BIT_GREY:
        grey = np.asarray(im).astype(np.uint32)  # [H, W], any byte order
        grey8 = ((grey * 255 + 32767) // 65535).astype(np.uint8)
        return np.repeat(grey8[:, :, None], 3, axis=2)
    kind = REFUSED_MODES.get(im.mode, "unsupported")
    raise DataError(path, f"image has {kind} pixels (Pillow mode {im.mode}); convert it to "
                          "8-bit RGB or greyscale, or 16-bit greyscale", where)


def read_image(path: str | Path, where=None) -> np.ndarray:
    """Read an image file strictly -> uint8 [H, W, 3] RGB."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise DataError(p, "image file is missing", where) from None
    except OSError as e:
        raise DataError(p, f"image file is unreadable ({e.strerror})", where) from None
    return decode_image(data, p, where)


def encode_png(rgb: np.ndarray, compress_level: int = 1) -> bytes:
    """uint8 [H, W, 3] RGB -> PNG bytes (fast compression: stores are written often)."""
    arr = np.ascontiguousarray(rgb)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"expected uint8 [H, W, 3] RGB, got {arr.dtype} {arr.shape}")
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


@lru_cache(maxsize=1)
def _umask() -> int:
    """The process umask (read once; os.umask can only be read by setting it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


FULL_DISK = (errno.ENOSPC, errno.EDQUOT)


def disk_full_error(path: str | Path) -> UgnaError:
    """The one-line error for a write to `path` that found its file system full."""
    return UgnaError(f"{path}: no space left on the device (writing it failed; nothing "
                     "half-written is kept): free some space and run the command again "
                     "(`ugna train --resume RUN_DIR` continues a run from its last checkpoint)")


@contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file that appears at `path` whole or not at all: written to a temp file beside
    it, fsynced, then renamed over it when the block ends (removed if the block raises). A full
    file system is one `UgnaError` naming `path` (`disk_full_error`)."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=p.parent)
    except OSError as e:
        if e.errno in FULL_DISK:
            raise disk_full_error(p) from None
        raise
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give what open() would
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno in FULL_DISK:
            raise disk_full_error(p) from None
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so that a reader never sees a partial file (see `atomic_open`)."""
    with atomic_open(path) as f:
        f.write(data)
