"""Image files: strict decoding (corrupt bytes are an error, not a grey picture) and atomic writes."""
from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ugna.errors import DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
TMP_PREFIX = ".tmp-"


def decode_image(data: bytes, path: str | Path, where=None) -> np.ndarray:
    """Encoded bytes -> uint8 [H, W, 3] RGB. Raises `DataError` naming `path` if undecodable."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise DataError(path, f"image cannot be decoded ({e})", where) from None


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


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so that a reader never sees a partial file (temp + fsync + replace)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
