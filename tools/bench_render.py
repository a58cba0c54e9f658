"""Renders per second at 224x224 for the GL backends, each beside raw pyrender drawing the same
geometry in the same run, so the wrapper's overhead is a ratio (not a timed test).

    .venv/bin/python tools/bench_render.py --fitted runs/psnr-world --data DATA [--frames 40]

`--fitted` is a directory holding fitted renderers as sub-directories named after them (what
`ugna psnr` leaves in its OUT). Raw pyrender loads the same saved geometry (the oracle's GLB
scene of the camera's street, the mesh backend's mesh.ply, the points backend's points.ply) into
one plain `pyrender.Scene` and renders RGB + depth with a plain `OffscreenRenderer`. Where the
backend inpaints empty pixels (mesh, points: `inpaint_empty`, a post-process raw pyrender does
not do), it is timed with and without it, so the drawing overhead is a ratio of its own.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np


def _timed(fn, cams, repeats: int) -> float:
    fn(cams[0])  # warm-up: GL upload, shader compilation
    t0 = time.perf_counter()
    for _ in range(repeats):
        for c in cams:
            fn(c)
    return repeats * len(cams) / (time.perf_counter() - t0)


def _raw_scene(name: str, fitted: Path, pr, trimesh, cams):
    """A plain pyrender scene of the geometry the backend draws, plus its render flags."""
    flags = pr.RenderFlags.NONE
    if name == "oracle":
        from ugna.data.synth import load_world

        world = load_world(fitted / "oracle" / "world")
        scene_name = world.scene_of(cams[0])
        tm = trimesh.load(world.dir / f"{scene_name}.glb", force="scene", process=False)
        scene = pr.Scene.from_trimesh_scene(tm, ambient_light=[0.3, 0.3, 0.3])
        scene.add(pr.DirectionalLight(intensity=3.0), pose=np.eye(4))
        return scene, flags
    scene = pr.Scene(ambient_light=[1.0, 1.0, 1.0])
    flags = pr.RenderFlags.FLAT
    if name == "mesh":
        tm = trimesh.load(fitted / "mesh" / "mesh.ply", process=False)
        scene.add(pr.Mesh.from_trimesh(tm, smooth=False))
    else:
        pc = trimesh.load(fitted / "points" / "points.ply", process=False)
        scene.add(pr.Mesh.from_points(np.asarray(pc.vertices, np.float32),
                                      colors=np.asarray(pc.colors)[:, :3]))
    return scene, flags


def bench(name: str, fitted: Path, cams, repeats: int) -> dict:
    import trimesh

    from ugna.gl import import_pyrender, offscreen_renderer, pyrender_camera
    from ugna.render import Appearance, load_fitted

    renderer = load_fitted(fitted / name)
    wrapped = _timed(lambda c: renderer.render([c], Appearance()), cams, repeats)
    plain = None
    if getattr(renderer.config, "inpaint_empty", False):
        renderer.config = dataclasses.replace(renderer.config, inpaint_empty=False)
        renderer._raster = None
        plain = _timed(lambda c: renderer.render([c], Appearance()), cams, repeats)

    pr = import_pyrender()
    scene, flags = _raw_scene(name, fitted, pr, trimesh, cams)
    cam0, _ = pyrender_camera(cams[0], znear=0.05, zfar=1000.0)
    node = scene.add(cam0, pose=np.eye(4))
    raw_r = offscreen_renderer(cams[0].width, cams[0].height)

    def raw(c):
        scene.set_pose(node, c.to_opengl())
        return raw_r.render(scene, flags=flags)

    raw_rate = _timed(raw, cams, repeats)
    nan = float("nan")
    return {"renderer": name, "wrapped/s": wrapped, "raw pyrender/s": raw_rate,
            "overhead (raw/wrapped)": raw_rate / wrapped,
            "wrapped, no inpainting/s": nan if plain is None else plain,
            "overhead without inpainting": nan if plain is None else raw_rate / plain}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fitted", required=True, type=Path, help="directory of fitted renderers")
    ap.add_argument("--data", required=True, help="dataset whose test cameras are rendered")
    ap.add_argument("--renderers", default="mesh,points,oracle", help="comma-separated names")
    ap.add_argument("--frames", type=int, default=40, help="cameras per timing loop")
    ap.add_argument("--repeats", type=int, default=3, help="timing loops")
    ap.add_argument("--size", type=int, default=224, help="square render size in pixels")
    args = ap.parse_args()

    from ugna.data.store import FrameStore
    from ugna.report.tables import markdown_table

    with FrameStore.open(args.data) as store:
        frames = store.frames(split="test", synthetic=False)
    frames = frames[:: max(1, len(frames) // args.frames)][: args.frames]
    # one street only, so the raw scene (one GLB) holds what the oracle draws
    scene = frames[0].scene
    cams = [f.camera.scaled(args.size, args.size) for f in frames if f.scene == scene]
    rows = [bench(n.strip(), args.fitted, cams, args.repeats) for n in args.renderers.split(",")]
    print(f"{len(cams)} cameras x {args.repeats} at {args.size}x{args.size}, scene {scene}")
    print(markdown_table(rows))


if __name__ == "__main__":
    main()
