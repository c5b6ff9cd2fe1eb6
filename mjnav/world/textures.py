"""The pool of small wall textures shipped in ``assets/textures`` (the package ``mjnav.assets``).

DeepMind Lab paints each texture region of a maze with one of a pool of wall textures.  Ours are
32x32 procedural patterns (bricks, stripes, checks, dots, noise) in distinct colours: small, so
software GL stays fast, and varied enough that a policy cannot rely on one look.

``python -m mjnav.world.textures`` regenerates the pool deterministically (it is committed).
"""

from __future__ import annotations

import functools
import sys
from importlib import resources
from pathlib import Path

import numpy as np

TEXTURE_SIZE = 32
POOL_SIZE = 16
_TEXTURE_DIR = resources.files("mjnav.assets") / "textures"

_PALETTE = np.array([
    (178, 34, 34), (70, 130, 180), (218, 165, 32), (46, 139, 87), (123, 104, 238), (205, 133, 63),
    (112, 128, 144), (199, 21, 133), (0, 139, 139), (189, 183, 107), (139, 69, 19), (72, 61, 139),
    (240, 128, 128), (85, 107, 47), (176, 196, 222), (160, 82, 45),
], dtype=np.float64)


def _pattern(kind: int, rng: np.random.Generator) -> np.ndarray:
    """A 32x32 mask in [0, 1] of one of five pattern kinds."""
    n = TEXTURE_SIZE
    r, c = np.mgrid[0:n, 0:n]
    if kind == 0:  # bricks
        row = r // 8
        mortar = (r % 8 == 0) | (((c + 8 * (row % 2)) % 16) == 0)
        return np.where(mortar, 0.0, 1.0)
    if kind == 1:  # stripes
        width = int(rng.integers(3, 7))
        return ((c // width) % 2).astype(float)
    if kind == 2:  # checks
        width = int(rng.integers(4, 9))
        return (((r // width) + (c // width)) % 2).astype(float)
    if kind == 3:  # dots
        period = int(rng.integers(6, 11))
        d = np.hypot((r % period) - period / 2, (c % period) - period / 2)
        return (d > period / 4).astype(float)
    return rng.random((n, n)) ** 0.5  # noise


def make_texture(index: int) -> np.ndarray:
    """Texture ``index`` of the pool as a (32, 32, 3) uint8 image; deterministic."""
    rng = np.random.default_rng(1000 + index)
    base = _PALETTE[index % len(_PALETTE)]
    mask = _pattern(index % 5, rng)[..., None]
    image = base * (0.55 + 0.45 * mask) + rng.normal(0.0, 6.0, (TEXTURE_SIZE, TEXTURE_SIZE, 1))
    return np.clip(image, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=None)
def pool_png_bytes() -> tuple[bytes, ...]:
    """The shipped texture pool as PNG file contents, in index order."""
    return tuple((_TEXTURE_DIR / f"wall_{i:02d}.png").read_bytes() for i in range(POOL_SIZE))


def write_pool(out_dir: Path) -> None:
    """Writes the texture pool as ``wall_NN.png`` files into ``out_dir``."""
    import imageio.v3 as iio

    out_dir.mkdir(parents=True, exist_ok=True)
    for i in range(POOL_SIZE):
        iio.imwrite(out_dir / f"wall_{i:02d}.png", make_texture(i))


if __name__ == "__main__":
    write_pool(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(str(_TEXTURE_DIR)))
