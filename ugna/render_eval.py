"""`ugna psnr`: fit (or load) several renderers on one dataset and compare them on held-out views.

Held-out views are the real frames of one split (default ``test``), never used for fitting
(renderers fit on the real ``train`` frames). Each backend renders every held-out camera with
the held-out frame's appearance (its image and session: NeRF-H uses the image's histogram, as
NeRF-W/DFNet evaluate; the oracle uses the session's lighting). Reported: PSNR, SSIM, fit
seconds, render milliseconds per frame, frames evaluated.

With the oracle, the report adds one row per training session: the ground-truth geometry drawn
under that session's lighting and transient objects instead of the held-out frame's. That is the
ceiling of a renderer that cannot see the held-out lighting (mesh, points, nerf-o): the gap from
the oracle's own row to it is appearance, not geometry.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ugna.data.imageio import atomic_write_bytes
from ugna.data.store import FrameStore
from ugna.devices import DEFAULT_DEVICE, resolve_device
from ugna.errors import UgnaError
from ugna.metrics import psnr, ssim
from ugna.render import (EVAL_APPEARANCES, Appearance, Renderer, fit_or_load, get_renderer,
                         load_fitted)


@dataclass
class EvalOptions:
    split: str = "test"
    """Split whose real frames are held out and rendered."""
    max_frames: int = 24
    """Evaluate at most this many held-out frames, evenly spread (0 = all)."""
    sheet_views: int = 4
    """Views shown in the side-by-side PNG sheet."""
    preset: str = "default"
    """Renderer preset (``configs/renderers/<name>.yaml``)."""
    refit: bool = False
    """Fit again even if OUT/<renderer> already holds a fit of the same data and preset."""
    device: str = DEFAULT_DEVICE
    """Torch device the renderers fit and render on: auto | cpu | cuda | cuda:N (OpenGL and
    numpy backends ignore it)."""
    appearance: str = "own"
    """The appearance each held-out view is rendered with: ``own`` (its own image and session,
    as NeRF-W / DFNet evaluate), ``session`` (the nearest other real frame of its session: the
    lighting without the pixels) or ``none``."""


BASELINES = ("flat (training mean colour)", "nearest training image")
BASELINE_NAMES = ("flat image", "nearest training image")


def heldout_frames(store: FrameStore, split: str, max_frames: int) -> list:
    frames = store.frames(split=split, synthetic=False)
    if max_frames and len(frames) > max_frames:
        idx = np.linspace(0, len(frames) - 1, max_frames).round().astype(int)
        frames = [frames[i] for i in idx]
    return frames


def appearance_for(store: FrameStore, frame, mode: str) -> Appearance | None:
    """The appearance `frame` is rendered with under `EvalOptions.appearance` = `mode`."""
    if mode == "none":
        return None
    if mode == "own":
        return Appearance(image=store.image(frame), session=frame.session)
    others = [g for g in store.frames(session=frame.session, synthetic=False) if g.id != frame.id]
    if not others:
        return Appearance(session=frame.session)
    d = [np.linalg.norm(g.camera.center - frame.camera.center) for g in others]
    return Appearance(image=store.image(others[int(np.argmin(d))]), session=frame.session)


def render_frames(renderer: Renderer, store: FrameStore, frames: list, progress: bool = True,
                  desc: str = "render", session: str | None = None, appearance: str = "own"):
    """Render each frame's camera with the `appearance` mode's appearance (or, given
    `session`, with that session's and no image) -> (rgb list, seconds rendering)."""
    images, seconds = [], 0.0
    for f in tqdm(frames, desc=desc, disable=not progress, leave=False):
        app = (appearance_for(store, f, appearance) if session is None
               else Appearance(session=session))
        t0 = time.perf_counter()
        out = renderer.render([f.camera], appearance=app)
        seconds += time.perf_counter() - t0
        images.append(out.rgb[0])
    return images, seconds


def training_lighting_rows(renderer: Renderer, store: FrameStore, frames: list, gts: list,
                           fit_s: float, progress: bool = True) -> list[dict]:
    """An exact renderer (the oracle) under each training session's lighting (see the module
    docstring); each row is marked ``ceiling``."""
    sessions = sorted({f.session for f in store.frames(split="train", synthetic=False)})
    rows = []
    for session in sessions:
        label = f"{renderer.spec.name}, {session} lighting"
        preds, seconds = render_frames(renderer, store, frames, progress, label, session)
        rows.append({**score_row(label, preds, gts, fit_s, seconds), "ceiling": True})
    return rows


def score_row(name: str, preds: list, gts: list, fit_s: float, render_s: float) -> dict:
    """One report row: mean PSNR / SSIM over the frames, fit and render times."""
    return {"renderer": name, "PSNR": float(np.mean([psnr(a, b) for a, b in zip(preds, gts)])),
            "SSIM": float(np.mean([ssim(a, b) for a, b in zip(preds, gts)])),
            "fit s": fit_s, "ms/frame": 1000 * render_s / len(gts), "frames": len(gts)}


BASELINE_FRAMES = 200
"""Training frames the flat baseline's mean colour is taken from (evenly spread)."""


def baseline_rows(store: FrameStore, frames: list, gts: list) -> tuple[list[dict], dict]:
    """The scores of renderers that know nothing -> (rows, sheet columns): ``flat`` (every
    pixel the training frames' mean colour) and ``nearest training image`` (the real training
    frame whose camera is nearest to the held-out one - among those looking within 45 degrees
    of it when there are any - resized to its size). A backend below them learned nothing."""
    import cv2

    from ugna.cameras import viewing_angle_deg

    train = store.frames(split="train", synthetic=False)
    if not train:
        return [], {}
    idx = np.linspace(0, len(train) - 1, min(BASELINE_FRAMES, len(train))).round().astype(int)
    mean = np.mean([store.image(train[i]).reshape(-1, 3).mean(0) for i in idx], axis=0)
    t0 = time.perf_counter()
    flat = [np.broadcast_to(np.round(mean).astype(np.uint8), gt.shape).copy() for gt in gts]
    flat_s = time.perf_counter() - t0
    centres = np.array([f.camera.center for f in train])
    forwards = np.array([f.camera.forward for f in train])
    t0 = time.perf_counter()
    near = []
    for f, gt in zip(frames, gts):
        d = np.linalg.norm(centres - f.camera.center, axis=1)
        facing = viewing_angle_deg(f.camera.forward, forwards) <= 45.0
        d = np.where(facing, d, np.inf) if facing.any() else d
        img = store.image(train[int(np.argmin(d))])
        near.append(cv2.resize(img, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_AREA))
    near_s = time.perf_counter() - t0
    rows = [score_row(BASELINES[0], flat, gts, 0.0, flat_s),
            score_row(BASELINES[1], near, gts, 0.0, near_s)]
    return rows, {BASELINES[1]: near}


def floor_warnings(rows: list[dict]) -> list[str]:
    """One line per renderer row whose PSNR is below the flat image's or the nearest training
    image's: such a backend draws this capture worse than knowing nothing of its geometry."""
    base = {r["renderer"]: r["PSNR"] for r in rows if r["renderer"] in BASELINES}
    out = []
    for r in rows:
        name = r["renderer"]
        if name in BASELINES or r.get("ceiling"):
            continue
        below = [f"the {short} ({base[b]:.2f} dB)" for b, short in zip(BASELINES, BASELINE_NAMES)
                 if b in base and r["PSNR"] < base[b]]
        if below:
            out.append(f"WARNING: {name} ({r['PSNR']:.2f} dB PSNR) is below "
                       + " and ".join(below) + " on this capture")
    return out


def evaluate_renderers(names: list[str], data: Path, out: Path, opts: EvalOptions,
                       progress: bool = True) -> tuple[list[dict], dict[str, str]]:
    """Fit or load each renderer, score it on the held-out frames, write the report into `out`
    -> (report rows, {renderer not evaluated: why})."""
    from ugna.report.figures import image_sheet
    from ugna.report.tables import markdown_table

    for name in names:  # a misspelt name fails before anything is fitted
        get_renderer(name)
    resolve_device(opts.device)  # so does a device this machine lacks
    if opts.appearance not in EVAL_APPEARANCES:
        raise UgnaError(f"appearance must be one of {', '.join(EVAL_APPEARANCES)}, "
                        f"got {opts.appearance!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows, sheet, skipped = [], {}, {}
    with FrameStore.open(data) as store:
        frames = heldout_frames(store, opts.split, opts.max_frames)
        if not frames:
            raise UgnaError(f"{data}: no real frames in split {opts.split!r} to hold out")
        gts = [store.image(f) for f in frames]
        pick = np.linspace(0, len(frames) - 1, min(opts.sheet_views, len(frames))).round().astype(int)
        sheet["ground truth"] = [gts[i] for i in pick]
        base_rows, base_sheet = baseline_rows(store, frames, gts)
        sheet.update({k: [v[i] for i in pick] for k, v in base_sheet.items()})
        for name in names:
            try:
                renderer, fit_s = fit_or_load(name, store, out / name, opts.preset, opts.refit,
                                              progress, device=opts.device)
            except UgnaError as e:  # e.g. the oracle on a dataset that is not the embedded world
                skipped[name] = str(e)
                continue
            preds, render_s = render_frames(renderer, store, frames, progress, f"render {name}",
                                            appearance=opts.appearance)
            rows.append(score_row(name, preds, gts, fit_s, render_s))
            sheet[name] = [preds[i] for i in pick]
            if renderer.spec.exact:  # the true geometry: add its training-lighting ceilings
                rows += training_lighting_rows(renderer, store, frames, gts, fit_s, progress)
    if not rows:
        raise UgnaError(f"{data}: no renderer could be evaluated: "
                        + "; ".join(f"{n}: {why}" for n, why in skipped.items()))
    rows += base_rows
    warnings = floor_warnings(rows)
    title = (f"{Path(data).name}: {opts.split} split, preset {opts.preset}, appearance "
             f"{opts.appearance}")
    doc = {"data": str(data), "split": opts.split, "preset": opts.preset,
           "appearance": opts.appearance, "rows": rows, "skipped": skipped,
           "warnings": warnings}
    atomic_write_bytes(out / "report.json", json.dumps(doc, indent=2).encode())
    notes = [f"`{n}` not evaluated: {why}" for n, why in skipped.items()]
    notes.append("`flat` and `nearest training image` are baselines that know nothing of the "
                 "scene (the training frames' mean colour; the nearest real training frame, "
                 "resized): a renderer below them learned nothing.")
    if any(r.get("ceiling") for r in rows):
        notes.append("`oracle, S lighting`: the ground-truth geometry under training session S's "
                     "lighting and transient objects, not the held-out frame's: the ceiling of a "
                     "renderer that cannot see the held-out lighting (mesh, points, nerf-o).")
    body = "".join(f"\n\n{n}" for n in notes)
    head = "".join(f"**{w}**\n\n" for w in warnings)
    atomic_write_bytes(out / "report.md", f"{head}# Renderer comparison: {title}\n\n"
                       f"{markdown_table(rows)}{body}\n\n![sheet](sheet.png)\n".encode())
    image_sheet(sheet, out / "sheet.png", title)
    return rows, skipped


def _cameras_from_json(path: Path) -> list:
    from ugna.cameras import Camera, PoseError
    from ugna.errors import DataError

    try:
        items = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(path, f"cannot read cameras ({e})") from None
    cams = []
    for i, d in enumerate(items if isinstance(items, list) else []):
        try:
            cams.append(Camera.from_dict(d))
        except (PoseError, KeyError, TypeError, ValueError) as e:
            raise DataError(path, f"bad camera: {e}", f"camera {i}") from None
    if not cams:
        raise DataError(path, "expected a non-empty JSON list of cameras")
    return cams


def render_to_pngs(renderer_dir: Path, out: Path, cameras: str | None = None, data: str | None = None,
                   split: str = "test", depth: bool = False, progress: bool = True,
                   device: str = DEFAULT_DEVICE) -> int:
    """Render a JSON camera list, or a dataset split's frames (with their appearance), to PNGs
    (on the torch `device`: auto | cpu | cuda | cuda:N, for the backends that run torch)."""
    from ugna.data.imageio import atomic_write_bytes, encode_png

    renderer = load_fitted(renderer_dir).to(resolve_device(device))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if cameras is not None:
        jobs = [(f"{i:05d}", cam, None) for i, cam in enumerate(_cameras_from_json(Path(cameras)))]
        store = None
    else:
        store = FrameStore.open(data)
        jobs = [(Path(f.name).with_suffix("").as_posix().replace("/", "__"), f.camera, f)
                for f in store.frames(split=split, synthetic=False)]
    for name, cam, frame in tqdm(jobs, desc="render", disable=not progress):
        app = None if frame is None else Appearance(image=store.image(frame), session=frame.session)
        res = renderer.render([cam], appearance=app)
        atomic_write_bytes(out / f"{name}.png", encode_png(res.rgb[0]))
        if depth and res.depth is not None:
            _write_depth_png(out / f"{name}.depth.png", res.depth[0])
    if store is not None:
        store.close()
    return len(jobs)


def _write_depth_png(path: Path, depth: np.ndarray) -> None:
    import cv2

    from ugna.data.imageio import atomic_write_bytes

    mm = np.clip(depth * 1000.0, 0, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", mm)
    atomic_write_bytes(path, buf.tobytes())
