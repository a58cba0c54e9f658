"""Procedural textures of the embedded world: facades, road, pavement; an atlas packer.

Every function takes a seeded ``numpy.random.Generator`` and returns uint8 sRGB images
[H, W, 3] (row 0 = top). Facades are drawn in metres on a `Canvas` (origin bottom-left) so that
their windows, doors and shop signs keep real-world sizes at any texel density. Each building
gets its own wall colour, window grid and a shop sign / mural with a distinctive colour pattern,
so that places can be told apart.
"""
from __future__ import annotations

import colorsys

import numpy as np
from scipy.ndimage import zoom

SIGN_PATTERNS = ("stripes", "diagonal", "dots", "checker", "blocks", "letters")


def hsv(h: float, s: float, v: float) -> np.ndarray:
    """HSV in [0, 1] (hue wraps) -> sRGB float [3]."""
    return np.array(colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1))))


def vivid(rng: np.random.Generator) -> np.ndarray:
    """A saturated sign colour (or, sometimes, black / white)."""
    r = rng.random()
    if r < 0.12:
        return np.full(3, rng.uniform(0.9, 1.0))
    if r < 0.2:
        return np.full(3, rng.uniform(0.03, 0.12))
    return hsv(rng.random(), rng.uniform(0.65, 1.0), rng.uniform(0.6, 1.0))


def to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


class Canvas:
    """A float RGB image addressed in metres from its bottom-left corner."""

    def __init__(self, width_m: float, height_m: float, ppm: float, color: np.ndarray):
        self.ppm = ppm
        self.w = max(8, int(round(width_m * ppm)))
        self.h = max(8, int(round(height_m * ppm)))
        self.img = np.empty((self.h, self.w, 3), np.float32)  # [H, W, 3] sRGB 0..1
        self.img[:] = color

    def _cols(self, x0: float, x1: float) -> slice:
        return slice(max(0, int(round(x0 * self.ppm))), min(self.w, int(round(x1 * self.ppm))))

    def _rows(self, y0: float, y1: float) -> slice:  # metres up -> image rows down
        return slice(max(0, self.h - int(round(y1 * self.ppm))), min(self.h, self.h - int(round(y0 * self.ppm))))

    def rect(self, x0, y0, x1, y1, color) -> None:
        self.img[self._rows(y0, y1), self._cols(x0, x1)] = color

    def region(self, x0, y0, x1, y1) -> np.ndarray:
        """A writable view of the pixels of a rectangle (metres)."""
        return self.img[self._rows(y0, y1), self._cols(x0, x1)]

    def coords(self, x0, y0, x1, y1) -> tuple[np.ndarray, np.ndarray]:
        """Metric coordinates (x [1, w], y [h, 1]) of the pixel centres of a rectangle."""
        rows, cols = self._rows(y0, y1), self._cols(x0, x1)
        xs = (np.arange(cols.start, cols.stop) + 0.5) / self.ppm
        ys = (self.h - np.arange(rows.start, rows.stop) - 0.5) / self.ppm
        return xs[None, :], ys[:, None]

    def circle(self, cx, cy, r, color) -> None:
        x, y = self.coords(cx - r, cy - r, cx + r, cy + r)
        self.region(cx - r, cy - r, cx + r, cy + r)[(x - cx) ** 2 + (y - cy) ** 2 <= r * r] = color


# -- walls -------------------------------------------------------------------------------------
def _grain(rng, h: int, w: int, amount: float) -> np.ndarray:
    """Fine noise plus soft blotches, [h, w, 1]."""
    fine = rng.normal(0.0, amount, (h, w, 1))
    coarse = rng.normal(0.0, amount * 1.5, (h // 16 + 2, w // 16 + 2))
    coarse = zoom(coarse, (h / coarse.shape[0], w / coarse.shape[1]), order=1)[:h, :w, None]
    return (fine + coarse).astype(np.float32)


def _wall(canvas: Canvas, rng, color: np.ndarray, kind: str) -> None:
    c = canvas
    c.img += _grain(rng, c.h, c.w, 0.025)
    if kind == "brick":
        course = max(2, int(round(0.25 * c.ppm)))
        c.img[::course] *= 0.78
        brick = 2 * course + 1
        for i, row in enumerate(range(0, c.h, course)):
            c.img[row:row + course, (i % 2) * course::brick] *= 0.82
    elif kind == "panels":
        step = max(4, int(round(rng.uniform(1.2, 2.0) * c.ppm)))
        c.img[::step] *= 0.7
        c.img[:, ::step] *= 0.7


# -- windows, doors, signs ---------------------------------------------------------------------
def _window(c: Canvas, rng, x0, y0, w, h, style: dict) -> None:
    f = style["frame_w"]
    c.rect(x0 - f, y0 - f, x0 + w + f, y0 + h + f, style["frame"])
    glass = c.region(x0, y0, x0 + w, y0 + h)
    if glass.size == 0:
        return
    tint = style["glass"]
    r = rng.random()
    if r < 0.12:
        tint = np.array([0.95, 0.8, 0.45])  # lit
    elif r < 0.35:
        tint = hsv(rng.random(), 0.35, rng.uniform(0.35, 0.7))  # curtains
    grad = np.linspace(1.25, 0.8, glass.shape[0], dtype=np.float32)[:, None, None]
    glass[:] = tint * grad
    if style["mullions"]:
        c.rect(x0 + w / 2 - f / 2, y0, x0 + w / 2 + f / 2, y0 + h, style["frame"])
        c.rect(x0, y0 + 0.62 * h, x0 + w, y0 + 0.62 * h + f, style["frame"])
    if style["shutters"] is not None:
        c.rect(x0 - f - 0.45 * w / 2, y0, x0 - f, y0 + h, style["shutters"])
        c.rect(x0 + w + f, y0, x0 + w + f + 0.45 * w / 2, y0 + h, style["shutters"])
    if style["sill"]:
        c.rect(x0 - 2 * f, y0 - 2.5 * f, x0 + w + 2 * f, y0 - f, style["frame"] * 0.85)


def _sign(c: Canvas, rng, x0, y0, x1, y1) -> None:
    """A shop sign / mural with a distinctive pattern of 2-3 vivid colours."""
    cols = [vivid(rng) for _ in range(3)]
    area = c.region(x0, y0, x1, y1)
    if area.size == 0:
        return
    area[:] = cols[0]
    _pattern(c, rng, SIGN_PATTERNS[rng.integers(len(SIGN_PATTERNS))], cols, x0, y0, x1, y1)
    border = 0.06
    c.rect(x0, y0, x1, y0 + border, cols[2])
    c.rect(x0, y1 - border, x1, y1, cols[2])


def _pattern(c: Canvas, rng, pattern: str, cols: list, x0, y0, x1, y1) -> None:
    px, py = c.coords(x0, y0, x1, y1)
    area = c.region(x0, y0, x1, y1)
    if pattern == "stripes":
        edges = np.cumsum(rng.uniform(0.12, 0.5, 64)) + x0
        area[:] = np.asarray(cols)[np.searchsorted(edges, px[0]) % 3][None, :, :]
    elif pattern == "diagonal":
        period, sign = rng.uniform(0.25, 0.7), rng.choice([-1.0, 1.0])
        area[((px + sign * py) / period).astype(int) % 2 == 1] = cols[1]
    elif pattern == "checker":
        s = rng.uniform(0.2, 0.5)
        area[((px // s + py // s) % 2).astype(bool)] = cols[1]
    elif pattern == "dots":
        for _ in range(int(rng.integers(3, 9))):
            r = rng.uniform(0.1, 0.45) * (y1 - y0)
            c.circle(rng.uniform(x0, x1), rng.uniform(y0, y1), r, cols[1 + rng.integers(2)])
    elif pattern == "blocks":
        for _ in range(int(rng.integers(3, 8))):
            bx, by = rng.uniform(x0, x1), rng.uniform(y0, y1)
            c.rect(bx, by, min(x1, bx + rng.uniform(0.3, 1.5)), min(y1, by + rng.uniform(0.2, 1.0)),
                   cols[1 + rng.integers(2)])
    else:  # letters: a word of glyph-like bars
        h = (y1 - y0) * 0.55
        x, yb = x0 + rng.uniform(0.2, 0.8), y0 + (y1 - y0 - h) / 2
        while x < x1 - 0.4:
            gw = rng.uniform(0.12, 0.3)
            c.rect(x, yb, x + gw, yb + h * rng.uniform(0.6, 1.0), cols[1])
            x += gw + rng.uniform(0.06, 0.25) + (0.3 if rng.random() < 0.15 else 0.0)


def _window_style(rng, wall: np.ndarray) -> dict:
    frame = np.full(3, 0.93) if rng.random() < 0.5 else (wall * rng.uniform(0.35, 0.6))
    return {"frame": frame, "frame_w": rng.uniform(0.06, 0.14),
            "glass": hsv(rng.uniform(0.5, 0.7), rng.uniform(0.1, 0.35), rng.uniform(0.15, 0.35)),
            "mullions": bool(rng.random() < 0.5), "sill": bool(rng.random() < 0.6),
            "shutters": hsv(rng.random(), 0.5, 0.55) if rng.random() < 0.25 else None}


def facade_texture(rng: np.random.Generator, width_m: float, height_m: float, ppm: float,
                   hue: float) -> tuple[np.ndarray, np.ndarray]:
    """One building front -> (texture uint8 [H, W, 3], its plain wall colour sRGB [3]).

    `hue` is the scene's palette centre; windows follow a floor grid, the ground floor is a
    shop (window, door, patterned sign) or a plain entrance; some facades carry a mural.
    """
    wall = hsv(hue + rng.normal(0, 0.07), rng.uniform(0.08, 0.55), rng.uniform(0.45, 0.92))
    c = Canvas(width_m, height_m, ppm, wall)
    _wall(c, rng, wall, rng.choice(["plaster", "brick", "panels"], p=[0.45, 0.35, 0.2]))
    ground = rng.uniform(3.6, 4.6)
    _ground_floor(c, rng, wall, width_m, ground)
    _upper_floors(c, rng, wall, width_m, height_m, ground)
    c.rect(0, height_m - 0.45, width_m, height_m, wall * 0.6)  # parapet
    return to_uint8(c.img), wall


def _upper_floors(c: Canvas, rng, wall, width_m, height_m, ground) -> None:
    floor_h = rng.uniform(2.8, 3.5)
    n_floors = int((height_m - ground - 0.6) // floor_h)
    col_step = rng.uniform(1.8, 3.2)
    n_cols = max(1, int((width_m - 0.8) // col_step))
    margin = (width_m - n_cols * col_step) / 2
    win_w, win_h = col_step * rng.uniform(0.4, 0.68), floor_h * rng.uniform(0.42, 0.62)
    style = _window_style(rng, wall)
    band = wall * rng.uniform(0.6, 0.8) if rng.random() < 0.5 else None
    mural = _mural_cells(rng, n_cols, n_floors)
    for k in range(n_floors):
        y = ground + k * floor_h
        if band is not None:
            c.rect(0, y - 0.12, width_m, y + 0.05, band)
        for j in range(n_cols):
            if (j, k) not in mural:
                _window(c, rng, margin + j * col_step + (col_step - win_w) / 2,
                        y + 0.85, win_w, win_h, style)
    if mural:
        js, ks = [m[0] for m in mural], [m[1] for m in mural]
        _sign(c, rng, margin + min(js) * col_step + 0.2, ground + min(ks) * floor_h + 0.4,
              margin + (max(js) + 1) * col_step - 0.2, ground + (max(ks) + 1) * floor_h - 0.2)


def _mural_cells(rng, n_cols: int, n_floors: int) -> set[tuple[int, int]]:
    """Window cells replaced by a mural (about one facade in four)."""
    if n_cols < 2 or n_floors < 2 or rng.random() > 0.28:
        return set()
    j0, k0 = int(rng.integers(0, n_cols - 1)), int(rng.integers(0, n_floors - 1))
    return {(j, k) for j in (j0, j0 + 1) for k in (k0, k0 + 1)}


def _ground_floor(c: Canvas, rng, wall, width_m, ground) -> None:
    door_w = rng.uniform(1.0, 1.5)
    door_x = rng.uniform(0.4, max(0.5, width_m - door_w - 0.4))
    door = hsv(rng.random(), rng.uniform(0.2, 0.7), rng.uniform(0.15, 0.55))
    if rng.random() < 0.75:  # a shop
        c.rect(0.3, 0.25, width_m - 0.3, ground - 1.05, wall * 0.45)
        glass = c.region(0.45, 0.4, width_m - 0.45, ground - 1.2)
        glass[:] = hsv(rng.uniform(0.5, 0.65), 0.2, rng.uniform(0.2, 0.4))
        glass *= np.linspace(1.3, 0.8, glass.shape[0], dtype=np.float32)[:, None, None]
        _sign(c, rng, 0.2, ground - 0.95, width_m - 0.2, ground - 0.2)
    else:
        style = _window_style(rng, wall)
        for x in np.arange(0.8, width_m - 1.6, 2.6):
            if abs(x + 0.5 - door_x - door_w / 2) > door_w:
                _window(c, rng, x, 1.0, 1.1, 1.5, style)
    c.rect(door_x - 0.1, 0.0, door_x + door_w + 0.1, 2.4, wall * 0.5)
    c.rect(door_x, 0.0, door_x + door_w, 2.3, door)


# -- ground ------------------------------------------------------------------------------------
def ground_texture(rng: np.random.Generator, length: float, road_width: float, outer: float,
                   ppm: float) -> np.ndarray:
    """Top-down map of one street's ground, x in [0, length], y in [-outer, outer] (canvas y =
    y + outer): asphalt with lane markings, a zebra crossing, manholes and patches between the
    kerbs; paving slabs outside them."""
    grey = rng.uniform(0.22, 0.36)
    c = Canvas(length, 2 * outer, ppm, np.array([grey, grey, grey * rng.uniform(0.95, 1.08)]))
    _pavement(c, rng, length, outer - road_width / 2, 0.0)
    _pavement(c, rng, length, outer - road_width / 2, outer + road_width / 2)
    road = c.region(0, outer - road_width / 2, length, outer + road_width / 2)
    road[:] = np.array([grey, grey, grey * rng.uniform(0.95, 1.08)])
    _road_markings(c, rng, length, road_width, outer)
    c.img += _grain(rng, c.h, c.w, 0.03)
    return to_uint8(c.img)


def _pavement(c: Canvas, rng, length: float, width: float, y0: float) -> None:
    base = hsv(rng.random(), rng.uniform(0.0, 0.2), rng.uniform(0.5, 0.75))
    area = c.region(0, y0, length, y0 + width)
    area[:] = base
    slab = rng.choice([0.5, 0.6, 0.8])
    x, y = c.coords(0, y0, length, y0 + width)
    i, j = (x // slab).astype(int), ((y - y0) // slab).astype(int)
    shade = rng.uniform(0.88, 1.1, (j.max() + 1, i.max() + 1))
    area *= shade[j, i][..., None]
    joint = ((x % slab) < 1.2 / c.ppm) | (((y - y0) % slab) < 1.2 / c.ppm)
    area[joint] *= 0.7


def _road_markings(c: Canvas, rng, length: float, road_width: float, outer: float) -> None:
    line = np.array([0.92, 0.92, 0.9]) if rng.random() < 0.7 else np.array([0.95, 0.8, 0.25])
    for x in np.arange(0.0, length, 6.0):  # dashed centre line
        c.rect(x, outer - 0.07, x + 3.0, outer + 0.07, line)
    for y in (outer - road_width / 2 + 2.0, outer + road_width / 2 - 2.12):  # parking bays
        c.rect(0, y, length, y + 0.12, line * 0.95)
    zebra = rng.uniform(0.2, 0.8) * length
    for y in np.arange(outer - road_width / 2 + 0.3, outer + road_width / 2 - 0.3, 0.9):
        c.rect(zebra, y, zebra + 3.0, y + 0.45, line)
    for _ in range(int(length // 15) + 1):
        x, y = rng.uniform(1, length - 1), outer + rng.uniform(-road_width / 2 + 1, road_width / 2 - 1)
        if rng.random() < 0.5:
            c.circle(x, y, 0.35, np.full(3, 0.15))  # manhole
        else:
            g = rng.uniform(0.15, 0.45)
            c.rect(x, y, x + rng.uniform(0.8, 3.0), y + rng.uniform(0.5, 1.5), np.full(3, g))


# -- atlas -------------------------------------------------------------------------------------
def pack_atlas(tiles: list[np.ndarray], width: int = 2048, pad: int = 4) -> tuple[np.ndarray, list]:
    """Shelf-pack uint8 tiles into one atlas -> (atlas [H, W, 3], per tile (x0, y0, w, h) px).

    Each tile is padded by `pad` replicated edge pixels so that mipmaps do not bleed.
    """
    width = max(width, max(t.shape[1] for t in tiles) + 2 * pad)
    order = sorted(range(len(tiles)), key=lambda i: -tiles[i].shape[0])
    rects: list = [None] * len(tiles)
    x = y = shelf = 0
    for i in order:
        h, w = tiles[i].shape[0] + 2 * pad, tiles[i].shape[1] + 2 * pad
        if x + w > width:
            x, y, shelf = 0, y + shelf, 0
        rects[i] = (x + pad, y + pad, w - 2 * pad, h - 2 * pad)
        x, shelf = x + w, max(shelf, h)
    atlas = np.zeros((y + shelf, width, 3), np.uint8)
    for t, (x0, y0, w, h) in zip(tiles, rects):
        atlas[y0 - pad:y0 + h + pad, x0 - pad:x0 + w + pad] = np.pad(t, ((pad, pad), (pad, pad), (0, 0)), "edge")
    return atlas, rects
