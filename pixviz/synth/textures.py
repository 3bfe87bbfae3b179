"""Procedural textures (numpy + OpenCV drawing) and their filtered lookup.

Every generator takes a ``numpy.random.Generator`` and returns an ``HxWx3`` uint8 image, row 0 at the top; the same
generator state gives the same bytes. :class:`Texture` keeps a mip pyramid and samples it trilinearly with
``cv2.remap`` (bilinear within a level, linear between levels), which is what keeps distant, fine textures from
aliasing into features that SIFT would track.
"""

from __future__ import annotations

import string
from dataclasses import dataclass, field

import cv2
import numpy as np

_REMAP_COLS = 1024  # cv2.remap wants 2-D maps under SHRT_MAX per side: samples are laid out in rows of this width


# --- lookup ---------------------------------------------------------------------------------------------------------
@dataclass
class Texture:
    """A texture with its mip pyramid; coordinates are level-0 texels (x right, y down, texel i spans [i, i+1])."""

    image: np.ndarray
    wrap: bool = False
    levels: list[np.ndarray] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        img = np.ascontiguousarray(self.image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        self.image = img
        self.levels = [img]
        while min(self.levels[-1].shape[:2]) > 1:
            h, w = self.levels[-1].shape[:2]
            half = (max(1, w // 2), max(1, h // 2))
            self.levels.append(cv2.resize(self.levels[-1], half, interpolation=cv2.INTER_AREA))

    @property
    def height(self) -> int:
        return self.image.shape[0]

    @property
    def width(self) -> int:
        return self.image.shape[1]

    def _bilinear(self, level: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        img = self.levels[level]
        h, w = img.shape[:2]
        mx = x * np.float32(w / self.width) - np.float32(0.5)
        my = y * np.float32(h / self.height) - np.float32(0.5)
        if self.wrap:
            mx, my = np.mod(mx, np.float32(w)), np.mod(my, np.float32(h))
            border = cv2.BORDER_WRAP
        else:
            mx, my = np.clip(mx, -1, w, out=mx), np.clip(my, -1, h, out=my)
            border = cv2.BORDER_REPLICATE
        n = len(x)
        rows = -(-n // _REMAP_COLS)
        maps = np.zeros((2, rows * _REMAP_COLS), np.float32)
        maps[0, :n], maps[1, :n] = mx, my
        out = cv2.remap(img, maps[0].reshape(rows, _REMAP_COLS), maps[1].reshape(rows, _REMAP_COLS),
                        cv2.INTER_LINEAR, borderMode=border)
        return out.reshape(-1, 3)[:n].astype(np.float32)

    def sample(self, x: np.ndarray, y: np.ndarray, lod: np.ndarray) -> np.ndarray:
        """Trilinear lookup at level-0 texel coordinates with level of detail ``lod`` (log2 of the footprint in
        texels); returns (N, 3) float32 in 0..255."""
        n_levels = len(self.levels)
        x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
        lod = np.clip(np.nan_to_num(np.asarray(lod, np.float32), nan=0.0), 0.0, n_levels - 1)
        lo = lod.astype(np.int32)  # floor: lod >= 0
        frac = (lod - lo)[:, None]
        if n_levels == 1 or lo.max() == lo.min():
            level = int(lo[0]) if len(lo) else 0
            c0 = self._bilinear(level, x, y)
            if level + 1 < n_levels:
                c0 += (self._bilinear(level + 1, x, y) - c0) * frac
            return c0
        out = np.empty((len(x), 3), dtype=np.float32)
        for level in np.flatnonzero(np.bincount(lo, minlength=n_levels)):
            idx = np.flatnonzero(lo == level)
            c0 = self._bilinear(int(level), x[idx], y[idx])
            if level + 1 < n_levels:
                c1 = self._bilinear(int(level) + 1, x[idx], y[idx])
                c0 += (c1 - c0) * frac[idx]
            out[idx] = c0
        return out


# --- noise ----------------------------------------------------------------------------------------------------------
def fbm(rng: np.random.Generator, h: int, w: int, beta: float = 2.0, *, min_freq: float = 1.0) -> np.ndarray:
    """Periodic fractal noise (power spectrum ~ 1/f^beta) in [0, 1], float32 (H, W)."""
    white = rng.standard_normal((h, w))
    fy = np.fft.fftfreq(h)[:, None] * h
    fx = np.fft.rfftfreq(w)[None, :] * w
    f = np.sqrt(fx**2 + fy**2)
    amp = np.where(f >= min_freq, np.maximum(f, 1e-9) ** (-beta / 2), 0.0)
    noise = np.fft.irfft2(np.fft.rfft2(white) * amp, s=(h, w))
    lo, hi = np.percentile(noise, [1, 99])
    return np.clip((noise - lo) / max(hi - lo, 1e-9), 0, 1).astype(np.float32)


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _colour(rng: np.random.Generator, base, spread: float) -> np.ndarray:
    return np.clip(np.asarray(base, dtype=np.float64) + rng.uniform(-spread, spread, 3), 0, 255)


def _word(rng: np.random.Generator, lo: int = 3, hi: int = 9) -> str:
    letters = string.ascii_uppercase + string.digits
    return "".join(rng.choice(list(letters), size=int(rng.integers(lo, hi + 1))))


def _text(img: np.ndarray, rng: np.random.Generator, x0: int, y0: int, x1: int, y1: int, colour) -> None:
    """Random words fitted into the box (x0, y0)-(x1, y1)."""
    font = int(rng.choice([cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX,
                           cv2.FONT_HERSHEY_TRIPLEX, cv2.FONT_HERSHEY_PLAIN]))
    word = " ".join(_word(rng) for _ in range(int(rng.integers(1, 3))))
    bw, bh = x1 - x0, y1 - y0
    if bw < 8 or bh < 6:
        return
    (tw, th), base = cv2.getTextSize(word, font, 1.0, 2)
    scale = 0.9 * min(bw / tw, bh / (th + base))
    thick = max(1, int(round(scale * 2)))
    (tw, th), base = cv2.getTextSize(word, font, scale, thick)
    org = ((bw - tw) // 2, (bh + th) // 2 - base // 2)
    region = img[y0:y1, x0:x1]
    patch = np.clip(region, 0, 255).astype(np.uint8)  # putText draws on 8-bit images only
    cv2.putText(patch, word, org, font, scale, tuple(float(c) for c in colour), thick, cv2.LINE_AA)
    drawn = (patch != np.clip(region, 0, 255).astype(np.uint8)).any(axis=2)
    region[drawn] = patch[drawn]


# --- facade elements ------------------------------------------------------------------------------------------------
def poster(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """A unique poster: coloured background, random shapes, a headline."""
    img = np.empty((h, w, 3), np.float32)
    img[:] = _colour(rng, (128, 128, 128), 120)
    for _ in range(int(rng.integers(6, 14))):
        c = tuple(float(v) for v in _colour(rng, (128, 128, 128), 127))
        kind = rng.integers(4)
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.integers(max(2, min(w, h) // 12), max(3, min(w, h) // 3)))
        if kind == 0:
            cv2.circle(img, (x, y), r, c, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x - r, y - r // 2), (x + r, y + r), c, -1, cv2.LINE_AA)
        elif kind == 2:
            pts = rng.integers(0, [w, h], size=(3, 2)).astype(np.int32)
            cv2.fillPoly(img, [pts], c, cv2.LINE_AA)
        else:
            cv2.line(img, (x, y), (int(rng.integers(0, w)), int(rng.integers(0, h))), c, max(1, r // 4), cv2.LINE_AA)
    band = int(h * rng.uniform(0.18, 0.3))
    top = bool(rng.integers(2))
    y0 = 0 if top else h - band
    img[y0 : y0 + band] = _colour(rng, (128, 128, 128), 120)
    _text(img, rng, 2, y0 + 1, w - 2, y0 + band - 1, _colour(rng, (128, 128, 128), 127))
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (235, 235, 230), max(1, min(w, h) // 40))
    return img


def window(rng: np.random.Generator, w: int, h: int, *, frame_col=None, arched: bool = False,
           unique: bool = True) -> np.ndarray:
    """A window: frame, mullions, glass with reflections, curtains (random when ``unique``)."""
    img = np.empty((h, w, 3), np.float32)
    frame_col = _colour(rng, (225, 222, 210), 20) if frame_col is None else np.asarray(frame_col, np.float32)
    img[:] = frame_col
    fw = max(2, w // 9)
    gy, gx = np.mgrid[0:h, 0:w]
    refl = fbm(rng, h, w, 2.6) if unique else np.clip(0.3 + 0.5 * (gx + gy) / (w + h), 0, 1)
    glass = np.stack([40 + 70 * refl, 55 + 75 * refl, 70 + 90 * refl], axis=2)
    inner = (slice(fw, h - fw), slice(fw, w - fw))
    img[inner] = glass[inner]
    if unique and rng.random() < 0.7:  # curtains
        cw = int((w - 2 * fw) * rng.uniform(0.15, 0.45))
        cc = _colour(rng, (150, 120, 110), 100)
        stripes = (np.sin(gx / max(1.0, rng.uniform(1.5, 4))) > 0)[..., None] * 25
        for side in (0, 1) if rng.random() < 0.6 else (int(rng.integers(2)),):
            xs = slice(fw, fw + cw) if side == 0 else slice(w - fw - cw, w - fw)
            img[fw : h - fw, xs] = cc + stripes[fw : h - fw, xs]
    # mullions
    img[:, w // 2 - fw // 3 : w // 2 + max(1, fw // 3)] = frame_col
    mid = int(h * (0.35 if unique and rng.random() < 0.5 else 0.5))
    img[mid - fw // 3 : mid + max(1, fw // 3)] = frame_col
    if arched:
        mask = np.zeros((h, w), np.uint8)
        cv2.ellipse(mask, (w // 2, w // 2), (w // 2, w // 2), 0, 180, 360, 255, -1)
        mask[w // 2 :] = 255
        img[mask == 0] = np.nan  # transparent: keeps the wall
    # sill
    img[h - max(2, fw) :] = frame_col * 0.85
    return img


def door(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    img = np.empty((h, w, 3), np.float32)
    wood = _colour(rng, (95, 60, 40), 35)
    grain = fbm(rng, h, w, 1.5)[..., None]
    img[:] = wood * (0.75 + 0.5 * grain)
    b = max(2, w // 10)
    for x0, x1 in ((b, w // 2 - b // 2), (w // 2 + b // 2, w - b)):
        for y0, y1 in ((b, h // 2 - b), (h // 2 + b, h - b)):
            cv2.rectangle(img, (x0, y0), (x1, y1), tuple(float(c) for c in wood * 0.6), max(1, b // 2))
    cv2.circle(img, (w // 2 - b, h // 2), max(1, b // 2), (200, 180, 90), -1, cv2.LINE_AA)
    return img


def _paste(dst: np.ndarray, src: np.ndarray, x: int, y: int) -> None:
    """Paste ``src`` at column x, row y, clipped; NaN pixels of ``src`` are transparent."""
    h, w = src.shape[:2]
    H, W = dst.shape[:2]
    x0, y0, x1, y1 = max(0, x), max(0, y), min(W, x + w), min(H, y + h)
    if x0 >= x1 or y0 >= y1:
        return
    s = src[y0 - y : y1 - y, x0 - x : x1 - x]
    d = dst[y0:y1, x0:x1]
    ok = ~np.isnan(s).any(axis=2)
    d[ok] = s[ok]


# --- wall materials -------------------------------------------------------------------------------------------------
def masonry(rng: np.random.Generator, w: int, h: int, ppm: float, *, block_w: float, block_h: float, base,
            spread: float, mortar, mortar_m: float = 0.012) -> np.ndarray:
    """Running-bond blocks (bricks or ashlar) with a random tone per block and a grain."""
    bw, bh = block_w * ppm, block_h * ppm
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    row = np.floor(ys / bh).astype(np.int64)
    shift = (row % 2) * 0.5 * bw
    col = np.floor((xs + shift) / bw).astype(np.int64)
    n_rows, n_cols = int(row.max()) + 1, int(col.max()) + 1
    # Mostly a change of brightness per block, a little of hue.
    tones = (0.3 * rng.uniform(-spread, spread, size=(n_rows, n_cols + 1, 3))
             + rng.uniform(-spread, spread, size=(n_rows, n_cols + 1, 1)))
    img = np.asarray(base, np.float32) + tones[row, col].astype(np.float32)
    grain = fbm(rng, h, w, 1.2)[..., None]
    img *= 0.88 + 0.24 * grain
    m = max(0.6, mortar_m * ppm)
    fy = ys - row * bh
    fx = xs + shift - col * bw
    joint = (fy < m) | (fx < m)
    img[joint] = mortar
    return img


def plaster(rng: np.random.Generator, w: int, h: int, base, spread: float = 18.0) -> np.ndarray:
    n = fbm(rng, h, w, 2.2)[..., None]
    fine = fbm(rng, h, w, 1.0)[..., None]
    return np.asarray(base, np.float32) * (0.85 + 0.3 * n) + spread * (fine - 0.5)


def stains(rng: np.random.Generator, img: np.ndarray, strength: float) -> np.ndarray:
    """Large-scale weathering: makes every part of a wall different from every other."""
    h, w = img.shape[:2]
    s = fbm(rng, h, w, 3.0)[..., None]
    drip = fbm(rng, max(2, h // 8), w, 2.0)
    drip = cv2.resize(drip, (w, h), interpolation=cv2.INTER_LINEAR)[..., None]
    return img * (1 - strength * (0.8 * s + 0.4 * drip) + 0.3 * strength)


# --- whole facades --------------------------------------------------------------------------------------------------
@dataclass
class FacadeSpec:
    """One textured wall: size in metres, a style ("office" is the repetitive one) and its number of floors."""

    width: float
    height: float
    style: str  # "landmark", "shops", "office", "townhouse", "tower", "side"
    floors: int = 3


def facade(rng: np.random.Generator, spec: FacadeSpec, ppm: float) -> np.ndarray:
    """A facade texture (uint8), ``round(height * ppm)`` rows by ``round(width * ppm)`` columns."""
    W, H = max(8, int(round(spec.width * ppm))), max(8, int(round(spec.height * ppm)))
    P = lambda m: max(1, int(round(m * ppm)))  # noqa: E731  metres -> texels
    style = spec.style
    if style in ("landmark", "tower"):
        img = masonry(rng, W, H, ppm, block_w=0.9, block_h=0.4, base=(196, 178, 140), spread=16,
                      mortar=(170, 160, 140), mortar_m=0.02)
        img = stains(rng, img, 0.35)
    elif style == "shops":
        img = masonry(rng, W, H, ppm, block_w=0.5, block_h=0.16, base=(150, 70, 55), spread=30, mortar=(190, 180, 165))
        img = stains(rng, img, 0.3)
    elif style == "office":
        img = np.empty((H, W, 3), np.float32)
        img[:] = (172, 176, 180)
    elif style == "townhouse":
        img = plaster(rng, W, H, _colour(rng, (215, 195, 160), 25))
        img = stains(rng, img, 0.4)
    else:  # side walls
        img = plaster(rng, W, H, _colour(rng, (185, 180, 170), 20))
        img = stains(rng, img, 0.35)

    floor_h = spec.height / max(1, spec.floors)
    if style == "office":
        # The repetitive facade: one window, pasted on a regular grid, on a plain wall.
        ww, wh = P(1.6), P(floor_h * 0.62)
        win = window(np.random.default_rng(12345), ww, wh, frame_col=(90, 95, 100), unique=False)
        pitch = P(2.4)
        nx = max(1, (W - P(1.0)) // pitch)
        x_off = (W - nx * pitch) // 2 + (pitch - ww) // 2
        for f in range(spec.floors):
            y = H - P((f + 1) * floor_h) + P(floor_h * 0.2)
            for i in range(nx):
                _paste(img, win, x_off + i * pitch, y)
            img[max(0, y - P(0.25)) : y - P(0.12)] = (150, 154, 158)  # floor band
    else:
        n_bays = max(1, int(spec.width / rng.uniform(3.0, 4.2)))
        bay = W / n_bays
        ground_floor = style in ("shops", "townhouse", "landmark")
        for f in range(spec.floors):
            y_top = H - P((f + 1) * floor_h)
            for b in range(n_bays):
                x0 = int(b * bay)
                if f == 0 and ground_floor:
                    _ground_bay(rng, img, style, x0, int(bay), y_top, P(floor_h), ppm, is_door=(b == n_bays // 2))
                    continue
                if style == "side" and rng.random() < 0.5:
                    continue
                ww = P(rng.uniform(1.0, 1.7)) if style != "landmark" else P(1.4)
                wh = int(P(floor_h) * rng.uniform(0.5, 0.7))
                win = window(rng, ww, wh, arched=(style in ("landmark", "tower") and f == spec.floors - 1))
                _paste(img, win, x0 + (int(bay) - ww) // 2, y_top + (P(floor_h) - wh) // 2)
                if rng.random() < 0.25:  # flower box
                    box = np.empty((P(0.3), ww, 3), np.float32)
                    box[:] = _colour(rng, (120, 80, 60), 30)
                    for _ in range(int(rng.integers(3, 9))):
                        cv2.circle(box, (int(rng.integers(0, ww)), int(rng.integers(0, box.shape[0]))),
                                   max(1, P(0.08)), tuple(float(c) for c in _colour(rng, (200, 60, 120), 55)), -1)
                    _paste(img, box, x0 + (int(bay) - ww) // 2, y_top + (P(floor_h) + wh) // 2)
            if f > 0:  # cornice band between floors
                band = slice(max(0, y_top + P(floor_h) - P(0.18)), y_top + P(floor_h))
                img[band] = img[band] * 0.8 + 40
        # posters and signs: unique high-contrast patches
        n_posters = {"landmark": 4, "shops": 3, "townhouse": 5, "side": 2, "tower": 1}.get(style, 2)
        for _ in range(n_posters):
            pw, ph = P(rng.uniform(0.7, 1.4)), P(rng.uniform(0.9, 1.8))
            _paste(img, poster(rng, pw, ph), int(rng.integers(0, max(1, W - pw))),
                   H - P(rng.uniform(1.0, 2.2)) - ph)
        if style in ("landmark", "tower"):
            top = P(0.9)
            img[:top] = img[:top] * 0.7 + 60  # parapet
            y = top + P(0.15)
            _text(img, rng, W // 6, y, W - W // 6, y + P(0.7), (70, 60, 50))
        if style == "tower":
            r = P(min(spec.width * 0.33, 2.5))
            c = (W // 2, P(spec.height * 0.28))
            cv2.circle(img, c, r, (240, 236, 225), -1, cv2.LINE_AA)
            cv2.circle(img, c, r, (40, 40, 40), max(1, P(0.08)), cv2.LINE_AA)
            for k in range(12):
                a = np.pi * 2 * k / 12
                p0 = (int(c[0] + 0.8 * r * np.sin(a)), int(c[1] - 0.8 * r * np.cos(a)))
                p1 = (int(c[0] + 0.95 * r * np.sin(a)), int(c[1] - 0.95 * r * np.cos(a)))
                cv2.line(img, p0, p1, (30, 30, 30), max(1, P(0.1)), cv2.LINE_AA)
            a1, a2 = rng.uniform(0, 2 * np.pi, 2)
            for a, L in ((a1, 0.5), (a2, 0.75)):
                cv2.line(img, c, (int(c[0] + L * r * np.sin(a)), int(c[1] - L * r * np.cos(a))), (20, 20, 20),
                         max(1, P(0.12)), cv2.LINE_AA)
    # plinth
    img[H - P(0.35) :] = img[H - P(0.35) :] * 0.7
    return _to_u8(img)


def _ground_bay(rng, img, style, x0, bw, y_top, fh, ppm, *, is_door):
    P = lambda m: max(1, int(round(m * ppm)))  # noqa: E731
    if is_door:
        dw, dh = min(bw - 2, P(2.0 if style == "landmark" else 1.2)), int(fh * 0.8)
        _paste(img, door(rng, dw, dh), x0 + (bw - dw) // 2, y_top + fh - dh)
        return
    if style == "shops":
        # shop front: sign board with a name, a display window with goods, an awning
        sign_h = P(0.6)
        sign = np.empty((sign_h, bw - P(0.3), 3), np.float32)
        sign[:] = _colour(rng, (110, 110, 110), 100)
        _text(sign, rng, 2, 1, sign.shape[1] - 2, sign_h - 1, _colour(rng, (128, 128, 128), 127))
        _paste(img, sign, x0 + P(0.15), y_top + P(0.25))
        win_h = fh - sign_h - P(1.0)
        disp = window(rng, bw - P(0.6), win_h, frame_col=_colour(rng, (60, 60, 60), 50))
        for _ in range(int(rng.integers(4, 12))):
            cx, cy = int(rng.integers(0, disp.shape[1])), int(rng.integers(disp.shape[0] // 2, disp.shape[0]))
            goods = tuple(float(c) for c in _colour(rng, (128, 128, 128), 127))
            cv2.rectangle(disp, (cx, cy), (cx + P(0.25), cy + P(0.3)), goods, -1)
        _paste(img, disp, x0 + P(0.3), y_top + sign_h + P(0.5))
    else:
        ww, wh = P(rng.uniform(1.1, 1.6)), int(fh * 0.55)
        _paste(img, window(rng, ww, wh), x0 + (bw - ww) // 2, y_top + int(fh * 0.2))


# --- tileable ground and object textures ----------------------------------------------------------------------------
def _blur_wrap(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of a tileable image (periodic borders)."""
    p = int(np.ceil(3 * sigma)) + 1
    padded = np.pad(img, ((p, p), (p, p), (0, 0)), mode="wrap")
    return cv2.GaussianBlur(padded, (0, 0), sigma)[p:-p, p:-p]


def pavement(rng: np.random.Generator, size: int, tiles: int) -> np.ndarray:
    """Square stone tiles with thin joints and a subtle tone per tile: repetitive and low in contrast."""
    t = size // tiles
    ys, xs = np.mgrid[0:size, 0:size]
    tone = rng.uniform(-5, 5, size=(tiles, tiles))[ys // t, xs // t]
    img = np.full((size, size, 3), (150, 147, 140), np.float32) + tone[..., None]
    img *= (0.96 + 0.08 * fbm(rng, size, size, 1.6))[..., None]
    joint = ((ys % t) < max(1, t // 40)) | ((xs % t) < max(1, t // 40))
    img[joint] *= 0.88
    return _to_u8(_blur_wrap(img, 0.8))


def grass(rng: np.random.Generator, size: int) -> np.ndarray:
    """Fine, low-contrast blades: no structure a feature could hold on to at a few metres."""
    n = fbm(rng, size, size, 0.6)
    c = fbm(rng, size, size, 2.4)
    g = 0.8 + 0.2 * n * 0.6 + 0.2 * c * 0.4
    return _to_u8(np.stack([70 * g, 118 * g, 48 * g], axis=2))


def foliage(rng: np.random.Generator, size: int) -> np.ndarray:
    """Leaves: high-contrast clumps (the crowns move it per image, so its features never make a track)."""
    clumps = fbm(rng, size, size, 1.4)
    leaves = fbm(rng, size, size, 0.3)
    v = 0.35 + 0.55 * clumps * 0.7 + 0.3 * leaves
    return _to_u8(np.stack([45 * v, 105 * v, 35 * v], axis=2) * 1.3)


def bark(rng: np.random.Generator, size: int) -> np.ndarray:
    n = cv2.resize(fbm(rng, size, size // 8, 1.5), (size, size), interpolation=cv2.INTER_LINEAR)
    v = 0.9 + 0.1 * n
    return _to_u8(np.stack([92 * v, 72 * v, 55 * v], axis=2))


def cloth(rng: np.random.Generator, size: int) -> np.ndarray:
    """Grey cloth with folds and a little pattern: tinted per person."""
    n = fbm(rng, size, size, 2.0)
    ys = np.mgrid[0:size, 0:size][0]
    stripes = (np.sin(ys * 2 * np.pi / (size / 8)) > 0.6) * 0.12
    return _to_u8(np.repeat(((0.75 + 0.25 * n - stripes) * 230)[..., None], 3, axis=2))


def smooth(rng: np.random.Generator, size: int, amp: float = 0.08) -> np.ndarray:
    """Near-uniform grey (skin, car paint, tyres, asphalt): tinted per object."""
    n = fbm(rng, size, size, 2.5)
    return _to_u8(np.repeat(((1 - amp + amp * n) * 235)[..., None], 3, axis=2))


def clouds(rng: np.random.Generator, size: int) -> np.ndarray:
    """Cloud density noise (grey), tileable."""
    return _to_u8(np.repeat((fbm(rng, size, size, 2.4, min_freq=2.0) * 255)[..., None], 3, axis=2))
