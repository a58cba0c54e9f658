"""The frame store: one dataset directory = an SQLite manifest + image files.

Layout::

    DATA/
      manifest.sqlite      frames (pose, intrinsics, scene/session/split/role, provenance) + meta
      images/...           real frames (relative paths as the source dataset named them)
      synthetic/...        rendered frames, added during training with their provenance

Crash safety (the paper's "improved storage", made robust): an image is written to a temporary
file and `os.replace`d into place *before* its manifest row is inserted; rows are inserted in one
transaction per batch (WAL journal). A process killed at any point leaves at most an orphan image
or temp file that no query can see; the store's writer removes them. A frame is visible only
once its row is committed, and a committed row always points at a complete image.

One writer at a time (`ugna.data.locking`): the first open of a store takes its lock and
removes orphans; an open while another process holds it reads without touching any file (a
live writer's staged images are not orphans), and its first write takes the lock or is refused
at once, naming the holder's PID. The lock is released on `close` (or by the OS on death).
"""
from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath

import numpy as np

from ugna.cameras import Camera, PoseError, intrinsics_matrix
from ugna.data.frame import Frame, Provenance
from ugna.data.imageio import TMP_PREFIX, atomic_write_bytes, encode_png, read_image
from ugna.data.locking import DirLock, acquire, try_acquire
from ugna.errors import DataError

MANIFEST = "manifest.sqlite"
POINTS_FILE = "sparse_points.npz"
"""A store's sparse points beside its manifest (``xyz`` [N, 3] world, ``rgb``; written by the
COLMAP and SfM importers)."""
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS frames (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL UNIQUE,
    path TEXT NOT NULL UNIQUE,
    scene TEXT NOT NULL, session TEXT NOT NULL, split TEXT NOT NULL, role TEXT NOT NULL,
    synthetic INTEGER NOT NULL,
    width INTEGER NOT NULL, height INTEGER NOT NULL,
    fx REAL NOT NULL, fy REAL NOT NULL, cx REAL NOT NULL, cy REAL NOT NULL,
    c2w TEXT NOT NULL,
    provenance TEXT
);
CREATE INDEX IF NOT EXISTS frames_select ON frames (split, role, synthetic, session, scene);
"""
_COLUMNS = ("id, name, path, scene, session, split, role, synthetic, width, height, "
            "fx, fy, cx, cy, c2w, provenance")


def safe_relpath(rel: str, root: Path, what: str = "path") -> str:
    """Return `rel` as a normalised POSIX relative path, refusing anything outside `root`."""
    p = PurePosixPath(str(rel).replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts or not p.parts:
        raise DataError(root, f"{what} {rel!r} escapes the dataset root")
    resolved = (root / p).resolve()
    if not resolved.is_relative_to(root.resolve()):
        raise DataError(root, f"{what} {rel!r} escapes the dataset root")
    return p.as_posix()


class FrameStore:
    """A dataset directory. Open with `FrameStore.open`, make with `FrameStore.create`."""

    def __init__(self, root: Path, conn: sqlite3.Connection, lock: DirLock | None = None):
        self.root = root
        self._conn = conn
        self._lock = lock

    # -- lifecycle -------------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | Path, meta: dict | None = None) -> "FrameStore":
        root = Path(root)
        lock = acquire(root, "frame store", create=True, reentrant=True)
        try:
            if (root / MANIFEST).exists():
                raise DataError(root, "a frame store already exists here")
            store = cls(root, cls._connect(root), lock)
        except BaseException:
            lock.release()
            raise
        store.set_meta({"schema_version": SCHEMA_VERSION, **(meta or {})})
        return store

    @classmethod
    def open(cls, root: str | Path) -> "FrameStore":
        root = Path(root)
        if not (root / MANIFEST).is_file():
            raise DataError(root, f"not a frame store (no {MANIFEST}); create one with "
                                  "`ugna data import` or `ugna data synth`")
        store = cls(root, cls._connect(root))
        version = store.meta.get("schema_version")
        if version != SCHEMA_VERSION:
            store.close()
            raise DataError(root / MANIFEST, f"schema version {version!r}, expected {SCHEMA_VERSION}")
        store._lock = try_acquire(root, reentrant=True)  # None: another process writes it
        if store._lock is not None and store._lock.first:
            store._remove_orphans()
        return store

    @staticmethod
    def _connect(root: Path) -> sqlite3.Connection:
        try:
            conn = sqlite3.connect(root / MANIFEST, timeout=30, isolation_level=None)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.executescript(_SCHEMA)
        except sqlite3.DatabaseError as e:
            raise DataError(root / MANIFEST, f"manifest is not a readable SQLite database ({e})") from None
        return conn

    def close(self) -> None:
        self._conn.close()
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def _writing(self) -> None:
        """Become the store's writer before changing anything (refused if another process is)."""
        if self._lock is None:
            self._lock = acquire(self.root, "frame store", reentrant=True)
            if self._lock.first:
                self._remove_orphans()

    def __enter__(self) -> "FrameStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            yield self._conn
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        self._conn.execute("COMMIT")

    # -- metadata --------------------------------------------------------------------------
    @property
    def meta(self) -> dict:
        return {k: json.loads(v) for k, v in self._conn.execute("SELECT key, value FROM meta")}

    def set_meta(self, values: dict) -> None:
        self._writing()
        with self._transaction() as c:
            c.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                          [(k, json.dumps(v)) for k, v in values.items()])

    # -- writing ---------------------------------------------------------------------------
    def add(self, items: Iterable[tuple[Frame, np.ndarray | bytes]], subdir: str | None = None) -> list[Frame]:
        """Add frames with their images in one transaction; returns the frames with ids/paths.

        Each image is an RGB uint8 [H, W, 3] array (stored as PNG) or already-encoded bytes
        (stored as they are, e.g. a copied JPEG). The image size must match the camera.
        Frames without a `path` are stored under ``images/`` (real) or ``synthetic/``.
        """
        self._writing()
        items = list(items)
        rels = [self._image_relpath(frame, image, subdir) for frame, image in items]
        self._check_unique([f.name for f, _ in items], rels)
        staged: list[tuple[Frame, str]] = []
        for (frame, image), rel in zip(items, rels):
            data = image if isinstance(image, bytes) else self._encode_checked(frame, image)
            atomic_write_bytes(self.root / rel, data)
            staged.append((frame, rel))
        if not staged:
            return []
        with self._transaction() as c:
            out = []
            for frame, rel in staged:
                try:
                    cur = c.execute(f"INSERT INTO frames ({_COLUMNS}) VALUES "
                                    "(NULL,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", self._row(frame, rel))
                except sqlite3.IntegrityError:
                    raise DataError(self.root / MANIFEST, "duplicate frame name or path",
                                    frame.name) from None
                out.append(frame.replace(id=cur.lastrowid, path=rel))
        return out

    def _check_unique(self, names: list[str], rels: list[str]) -> None:
        """Refuse duplicate names/paths (in the batch or the store) before any file is written,
        so a rejected batch never overwrites an existing frame's image."""
        for col, values in (("name", names), ("path", rels)):
            seen: set[str] = set()
            for v in values:
                if v in seen:
                    raise DataError(self.root / MANIFEST, f"duplicate frame {col} in one batch", v)
                seen.add(v)
            for i in range(0, len(values), 500):
                chunk = values[i:i + 500]
                marks = ",".join("?" * len(chunk))
                hit = self._conn.execute(f"SELECT {col} FROM frames WHERE {col} IN ({marks}) LIMIT 1",
                                         chunk).fetchone()
                if hit:
                    raise DataError(self.root / MANIFEST, f"duplicate frame {col}: already in the store",
                                    hit[0])

    def _image_relpath(self, frame: Frame, image, subdir: str | None) -> str:
        if frame.path is not None:
            return safe_relpath(frame.path, self.root, "image path")
        base = subdir or ("synthetic" if frame.synthetic else "images")
        name = safe_relpath(frame.name, self.root, "frame name")
        if isinstance(image, np.ndarray) and not name.lower().endswith(".png"):
            name = str(PurePosixPath(name).with_suffix("")) + ".png"
        return f"{base}/{name}"

    @staticmethod
    def _encode_checked(frame: Frame, image: np.ndarray) -> bytes:
        cam = frame.camera
        if image.shape[:2] != (cam.height, cam.width):
            raise DataError(None, f"image is {image.shape[1]}x{image.shape[0]} but its camera is "
                                  f"{cam.width}x{cam.height}", frame.name)
        return encode_png(image)

    @staticmethod
    def _row(f: Frame, rel: str) -> tuple:
        c = f.camera
        prov = None if f.provenance is None else json.dumps(f.provenance.to_dict())
        return (f.name, rel, f.scene, f.session, f.split, f.role, int(f.synthetic), c.width,
                c.height, c.fx, c.fy, c.cx, c.cy, json.dumps(c.c2w.reshape(-1).tolist()), prov)

    def remove(self, frames: Iterable[Frame]) -> int:
        """Delete frames (rows first, in one transaction; then their image files)."""
        self._writing()
        ids = [f.id for f in frames]
        rows = [self._conn.execute("SELECT path FROM frames WHERE id=?", (i,)).fetchone() for i in ids]
        with self._transaction() as c:
            c.executemany("DELETE FROM frames WHERE id=?", [(i,) for i in ids])
        for r in rows:
            if r is not None:
                (self.root / r[0]).unlink(missing_ok=True)
        return sum(r is not None for r in rows)

    def remove_orphans(self) -> int:
        """Delete temp files and image files that no committed row references (after a kill).
        Only the store's writer may: another process's staged images look the same."""
        if self._lock is None:
            self._lock = acquire(self.root, "frame store", reentrant=True)
        return self._remove_orphans()

    def _remove_orphans(self) -> int:
        known = {r[0] for r in self._conn.execute("SELECT path FROM frames")}
        removed = 0
        for sub in ("images", "synthetic"):
            for p in (self.root / sub).rglob("*") if (self.root / sub).is_dir() else ():
                if p.is_file() and (p.name.startswith(TMP_PREFIX)
                                    or p.relative_to(self.root).as_posix() not in known):
                    p.unlink()
                    removed += 1
        return removed

    # -- reading ---------------------------------------------------------------------------
    def frames(self, split: str | None = None, role: str | None = None, session: str | None = None,
               scene: str | None = None, synthetic: bool | None = None) -> list[Frame]:
        """Frames matching every given filter, in insertion order."""
        where, args = [], []
        for col, val in (("split", split), ("role", role), ("session", session), ("scene", scene)):
            if val is not None:
                where.append(f"{col}=?")
                args.append(val)
        if synthetic is not None:
            where.append("synthetic=?")
            args.append(int(synthetic))
        sql = f"SELECT {_COLUMNS} FROM frames"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [self._frame(r) for r in self._conn.execute(sql + " ORDER BY id", args)]

    def get(self, frame_id: int) -> Frame:
        r = self._conn.execute(f"SELECT {_COLUMNS} FROM frames WHERE id=?", (frame_id,)).fetchone()
        if r is None:
            raise KeyError(f"no frame with id {frame_id} in {self.root}")
        return self._frame(r)

    def __len__(self) -> int:
        return self._conn.execute("SELECT COUNT(*) FROM frames").fetchone()[0]

    def _frame(self, r) -> Frame:
        (fid, name, path, scene, session, split, role, synthetic, w, h, fx, fy, cx, cy, c2w, prov) = r
        try:
            cam = Camera(np.array(json.loads(c2w)).reshape(4, 4), intrinsics_matrix(fx, fy, cx, cy), w, h)
        except PoseError as e:
            raise DataError(self.root / MANIFEST, str(e), name) from None
        return Frame(name=name, camera=cam, scene=scene, session=session, split=split, role=role,
                     synthetic=bool(synthetic), path=path, id=fid,
                     provenance=None if prov is None else Provenance.from_dict(json.loads(prov)))

    def image_path(self, frame: Frame) -> Path:
        return self.root / safe_relpath(frame.path, self.root, "image path")

    def image(self, frame: Frame) -> np.ndarray:
        """The frame's image, uint8 [H, W, 3] RGB."""
        return read_image(self.image_path(frame), where=frame.name)
