"""Procedural textures: per-instance, keypoint-rich images so descriptors can tell objects apart."""

from __future__ import annotations

import cv2
import numpy as np

# Base colours (BGR) and a pattern per material; each instance draws its own variations.
MATERIALS: dict[str, tuple[tuple[int, int, int], str]] = {
    "wood": ((60, 105, 150), "grain"),
    "fabric": ((120, 80, 60), "weave"),
    "metal": ((150, 150, 145), "brushed"),
    "plastic": ((200, 200, 195), "speckle"),
    "screen": ((25, 22, 20), "screen"),
    "foliage": ((40, 120, 50), "leaves"),
    "ceramic": ((70, 90, 170), "speckle"),
    "cardboard": ((90, 140, 180), "speckle"),
    "books": ((80, 80, 80), "spines"),
    "paper": ((235, 235, 235), "scribble"),
    "wall": ((200, 205, 210), "plaster"),
    "floor": ((110, 120, 130), "tiles"),
    "concrete": ((150, 150, 150), "plaster"),
}


def _noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) smooth value noise in [-1, 1] from a (cells x cells) random grid."""
    grid = rng.uniform(-1.0, 1.0, (cells, cells)).astype(np.float32)
    return cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)


def make_texture(material: str, rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8 BGR texture of ``material``, unique to the generator's state."""
    base_bgr, pattern = MATERIALS[material]
    tint = rng.uniform(0.8, 1.2) * rng.uniform(0.92, 1.08, 3)
    base = np.clip(np.array(base_bgr, np.float32) * tint, 5, 250)
    img = np.empty((size, size, 3), np.float32)
    img[:] = base
    shade = 18.0 * _noise(rng, size, 8) + 8.0 * _noise(rng, size, 32)
    if pattern == "grain":
        y = np.arange(size, dtype=np.float32)[:, None]
        shade += 14.0 * np.sin(y * rng.uniform(0.15, 0.4) + 6.0 * _noise(rng, size, 4))
    elif pattern == "weave":
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
        shade += 10.0 * np.sin(xx * 1.3) * np.sin(yy * 1.3)
    elif pattern == "brushed":
        streaks = cv2.blur(rng.normal(0, 25, (size, size)).astype(np.float32), (1, 31))
        shade += streaks
    elif pattern == "tiles":
        step = size // 4
        img[::step, :] *= 0.55
        img[:, ::step] *= 0.55
    elif pattern == "spines":
        x = 0
        while x < size:
            w = int(rng.integers(8, 24))
            img[:, x : x + w] = rng.uniform(30, 220, 3)
            x += w + 1
    elif pattern == "leaves":
        for _ in range(60):
            c = (int(rng.integers(0, size)), int(rng.integers(0, size)))
            axes = (int(rng.integers(6, 20)), int(rng.integers(3, 8)))
            col = (base * rng.uniform(0.5, 1.5, 3)).clip(0, 255).tolist()
            cv2.ellipse(img, c, axes, float(rng.uniform(0, 180)), 0, 360, col, -1)
    elif pattern == "screen":
        shade *= 0.3
    img += shade[:, :, None]
    out = np.clip(img, 0, 255).astype(np.uint8)
    _draw_marks(out, rng, pattern)
    return out


def _draw_marks(img: np.ndarray, rng: np.random.Generator, pattern: str) -> None:
    """Instance-specific marks (stickers, labels, scuffs, print): keypoints for SIFT."""
    size = img.shape[0]
    n_marks = 4 if pattern in ("screen", "plaster") else 12
    for _ in range(n_marks):
        colour = rng.uniform(0, 255, 3).tolist()
        kind = rng.integers(0, 4)
        x, y = int(rng.integers(0, size)), int(rng.integers(0, size))
        r = int(rng.integers(4, size // 8))
        if kind == 0:
            cv2.circle(img, (x, y), r, colour, -1 if rng.random() < 0.5 else 2, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + r, y + int(rng.integers(4, size // 8))), colour, -1)
        elif kind == 2:
            cv2.line(
                img,
                (x, y),
                (int(rng.integers(0, size)), int(rng.integers(0, size))),
                colour,
                int(rng.integers(1, 4)),
                cv2.LINE_AA,
            )
        else:
            text = "".join(rng.choice(list("ABCDEFGHKMNPRSTXZ0123456789"), int(rng.integers(2, 5))))
            cv2.putText(
                img,
                text,
                (x, y),
                cv2.FONT_HERSHEY_SIMPLEX,
                rng.uniform(0.4, 1.0),
                colour,
                int(rng.integers(1, 3)),
                cv2.LINE_AA,
            )
