"""Procedural, seeded, tileable RGB textures for the scenes (numpy only, a few ms each).

Every generator takes a ``numpy.random.Generator`` and a size ``n`` (a power of two) and returns an
``(n, n, 3)`` uint8 image that tiles seamlessly (left edge continues the right one, top the bottom), so
a floor or a wall repeating it shows no seams. Optical flow needs texture: every generator mixes a
coarse pattern (planks, tiles, bricks, patches) with fine grain, and keeps enough contrast for a
128x128 camera a few metres away.

Kinds (:data:`GENERATORS`): ``wood`` (planks with grain), ``tiles`` (square tiles with grout),
``carpet`` (fine two-tone noise), ``bricks`` (running bond), ``panels`` (vertical boards), ``plaster``
(mottled noise with speckle), ``grass`` (green noise with blades and earth patches), ``earth``, ``gravel``,
``bark``, ``foliage``, ``rock``.
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

Colour = np.ndarray  # (3,) float in [0, 1]


def value_noise(rng: np.random.Generator, n: int, cells: tuple[int, ...] = (4, 8, 16, 32),
                weights: tuple[float, ...] | None = None, aspect: tuple[int, int] = (1, 1)) -> np.ndarray:
    """Tileable multi-octave value noise in [0, 1]. ``aspect=(ay, ax)`` divides the cell counts along
    y and x (stretched grain). Shape: (n, n) float32"""
    weights = weights or tuple(0.5 ** i for i in range(len(cells)))
    acc = np.zeros((n, n), np.float32)
    for c, w in zip(cells, weights):
        cy, cx = max(1, c // aspect[0]), max(1, c // aspect[1])
        g = rng.random((cy, cx)).astype(np.float32)
        p = 2  # wrap-pad two cells so cubic interpolation is periodic, then crop the middle
        big = cv2.resize(np.pad(g, p, mode="wrap"), (n * (cx + 2 * p) // cx, n * (cy + 2 * p) // cy),
                         interpolation=cv2.INTER_CUBIC)
        oy, ox = n * p // cy, n * p // cx
        acc += w * big[oy:oy + n, ox:ox + n]
    acc -= acc.min()
    return acc / max(float(acc.max()), 1e-6)


def _mix(a: Colour, b: Colour, t: np.ndarray) -> np.ndarray:
    return a[None, None] * (1 - t[..., None]) + b[None, None] * t[..., None]


def _u8(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8))


def _jitter(rng: np.random.Generator, c, amount: float) -> Colour:
    return np.clip(np.asarray(c, float) + rng.uniform(-amount, amount, 3), 0, 1)


def _speckle(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.random((n, n)).astype(np.float32)


def wood(rng: np.random.Generator, n: int) -> np.ndarray:
    base = _jitter(rng, (0.55, 0.36, 0.2), 0.12)
    planks = int(rng.integers(4, 9))
    rows = np.arange(n) * planks // n
    tone = rng.uniform(0.75, 1.2, planks)[rows][:, None]
    grain = value_noise(rng, n, (16, 32, 64), aspect=(1, 16))
    img = base[None, None] * (tone * (0.75 + 0.45 * grain))[..., None]
    seam = (np.arange(n) % (n // planks)) < max(1, n // 128)
    img[seam] *= 0.45
    return _u8(img)


def tiles(rng: np.random.Generator, n: int) -> np.ndarray:
    base = _jitter(rng, rng.choice([(0.8, 0.8, 0.78), (0.6, 0.65, 0.7), (0.75, 0.6, 0.5)]), 0.1)
    k = int(rng.choice([2, 4]))
    idx = (np.arange(n) * k // n)
    tone = rng.uniform(0.8, 1.15, (k, k))[idx][:, idx]
    img = base[None, None] * (tone * (0.9 + 0.2 * _speckle(rng, n)))[..., None]
    grout = (np.arange(n) % (n // k)) < max(2, n // 64)
    img[grout, :] = img[:, grout] = 0.3 * base + 0.1
    return _u8(img)


def _pebbles(rng: np.random.Generator, n: int, count: int, r: tuple[float, float]) -> np.ndarray:
    """Tileable field of round blobs with random signed tones in [-1, 1] (0 elsewhere). Shape: (n, n)"""
    out = np.zeros((n, n), np.float32)
    for _ in range(count):
        c, rad, tone = rng.uniform(0, n, 2), rng.uniform(*r), rng.uniform(-1, 1)
        for dx in (-n, 0, n):
            for dy in (-n, 0, n):
                cv2.circle(out, (int(c[0] + dx), int(c[1] + dy)), int(rad), float(tone), -1, cv2.LINE_AA)
    return out


def carpet(rng: np.random.Generator, n: int) -> np.ndarray:
    a = _jitter(rng, rng.choice([(0.5, 0.2, 0.2), (0.25, 0.3, 0.45), (0.4, 0.4, 0.35)]), 0.1)
    b = np.clip(a * rng.uniform(0.4, 0.7), 0, 1)
    k = int(rng.choice([8, 16]))
    y, x = np.mgrid[0:n, 0:n] * k // n
    pattern = ((x + y) % 2 if rng.random() < 0.5 else (x % 2) * (y % 2)).astype(np.float32)
    t = 0.35 * value_noise(rng, n, (8, 16, 32)) + 0.3 * _speckle(rng, n) + 0.35 * pattern
    return _u8(_mix(b, a, t))


def bricks(rng: np.random.Generator, n: int) -> np.ndarray:
    base = _jitter(rng, rng.choice([(0.62, 0.3, 0.22), (0.7, 0.66, 0.6), (0.5, 0.45, 0.4)]), 0.08)
    rows, cols = 8, 4
    h, w = n // rows, n // cols
    y, x = np.mgrid[0:n, 0:n]
    r = y // h
    xs = (x + (r % 2) * (w // 2)) % n
    c = xs // w
    tone = rng.uniform(0.75, 1.2, (rows, cols))[r, c]
    img = base[None, None] * (tone * (0.85 + 0.3 * value_noise(rng, n, (32, 64))))[..., None]
    mortar = ((y % h) < max(2, n // 100)) | ((xs % w) < max(2, n // 100))
    img[mortar] = np.array([0.8, 0.78, 0.74]) * rng.uniform(0.6, 1.0)
    return _u8(img)


def panels(rng: np.random.Generator, n: int) -> np.ndarray:
    base = _jitter(rng, rng.choice([(0.75, 0.72, 0.65), (0.45, 0.5, 0.55), (0.6, 0.5, 0.4)]), 0.1)
    k = int(rng.integers(3, 7))
    cols = np.arange(n) * k // n
    tone = rng.uniform(0.7, 1.2, k)[cols][None, :]
    grain = value_noise(rng, n, (16, 32, 64), aspect=(8, 1))
    img = base[None, None] * (tone * (0.8 + 0.35 * grain))[..., None]
    img[:, (np.arange(n) % (n // k)) < max(2, n // 96)] *= 0.35
    return _u8(img)


def plaster(rng: np.random.Generator, n: int) -> np.ndarray:
    a = _jitter(rng, rng.choice([(0.85, 0.82, 0.75), (0.7, 0.78, 0.8), (0.8, 0.7, 0.6)]), 0.08)
    t = 0.7 * value_noise(rng, n, (4, 8, 16, 32)) + 0.3 * _speckle(rng, n)
    return _u8(_mix(a * 0.55, a, t))


def grass(rng: np.random.Generator, n: int) -> np.ndarray:
    g = _jitter(rng, (0.3, 0.5, 0.18), 0.08)
    soil = _jitter(rng, (0.42, 0.33, 0.2), 0.06)
    blades = value_noise(rng, n, (32, 64, 128))
    img = _mix(g * 0.6, g * 1.4, 0.6 * blades + 0.4 * _speckle(rng, n))
    img *= 1 + 0.3 * _pebbles(rng, n, n // 8, (n / 128, n / 48))[..., None]  # clumps and flowers-ish dots
    patches = value_noise(rng, n, (2, 4, 8))
    m = np.clip((patches - 0.62) * 6, 0, 1)
    return _u8(np.clip(img * (1 - m[..., None]) + _mix(soil * 0.6, soil, blades) * m[..., None], 0, 1))


def earth(rng: np.random.Generator, n: int) -> np.ndarray:
    a = _jitter(rng, (0.45, 0.35, 0.22), 0.04)
    t = 0.6 * value_noise(rng, n, (4, 8, 16, 32, 64)) + 0.4 * _speckle(rng, n)
    img = _mix(a * 0.5, a * 1.15, t) * (1 + 0.45 * _pebbles(rng, n, n // 6, (n / 128, n / 32)))[..., None]
    return _u8(np.clip(img, 0, 1))


def gravel(rng: np.random.Generator, n: int) -> np.ndarray:
    a = _jitter(rng, (0.55, 0.53, 0.5), 0.08)
    t = value_noise(rng, n, (64, 128), (1.0, 0.7))
    return _u8(_mix(a * 0.35, a * 1.25, np.clip(0.7 * t + 0.3 * _speckle(rng, n), 0, 1)))


def bark(rng: np.random.Generator, n: int) -> np.ndarray:
    a = _jitter(rng, (0.35, 0.25, 0.17), 0.06)
    t = value_noise(rng, n, (8, 16, 32, 64), aspect=(8, 1))
    return _u8(_mix(a * 0.4, a * 1.3, t))


def foliage(rng: np.random.Generator, n: int) -> np.ndarray:
    a = _jitter(rng, (0.2, 0.42, 0.14), 0.08)
    t = 0.5 * value_noise(rng, n, (8, 16, 32)) + 0.5 * _speckle(rng, n)
    return _u8(_mix(a * 0.35, a * 1.3, t))


def rock(rng: np.random.Generator, n: int) -> np.ndarray:
    a = _jitter(rng, (0.5, 0.48, 0.45), 0.1)
    t = value_noise(rng, n, (4, 8, 16, 32, 64))
    return _u8(_mix(a * 0.45, a * 1.2, 0.8 * t + 0.2 * _speckle(rng, n)))


GENERATORS: dict[str, Callable[..., np.ndarray]] = {
    f.__name__: f for f in (wood, tiles, carpet, bricks, panels, plaster, grass, earth, gravel, bark, foliage, rock)}


def make_texture(kind: str, rng: np.random.Generator, n: int = 256) -> np.ndarray:
    """A tileable texture of ``kind``. Shape: (n, n, 3) uint8"""
    if n & (n - 1) or n < 16:
        raise ValueError(f"texture size must be a power of two >= 16, got {n}")
    return GENERATORS[kind](rng, n)
