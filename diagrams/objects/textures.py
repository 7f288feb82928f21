"""Procedural, corner-rich textures for the catalog's objects.

Each texture is an irregular checkerboard (random column widths and row heights)
whose cells alternate between a dark and a light shade of one colour palette,
sprinkled with small random rectangles and triangles in the palette's accent
colours. Every cell corner is a strong corner for ``cv2.goodFeaturesToTrack``,
and the irregular spacing avoids the periodic patterns that make Lucas-Kanade
tracking jump by one period. Different palettes (hues) go on different links, so
colour also separates the bodies.

The PNG files are generated once from a fixed seed by running this module
(``python -m diagrams.objects.make_textures``) and committed under
``diagrams/models/textures/``; nothing is generated at run time.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "PALETTES",
    "TEXTURE_DIR",
    "TEXTURE_NAMES",
    "TEXTURE_SEED",
    "generate_texture",
    "texture_path",
    "texture_uri",
    "write_textures",
]

#: The seed the committed textures were generated from.
TEXTURE_SEED = 20260213

#: Where the committed PNG files live.
TEXTURE_DIR = Path(__file__).resolve().parent.parent / "models" / "textures"

#: Palettes as (dark, light, accent, accent) RGB triples, 0..255.
PALETTES: dict[str, tuple[tuple[int, int, int], ...]] = {
    "red": ((90, 10, 10), (250, 140, 120), (255, 230, 60), (30, 30, 30)),
    "blue": ((10, 25, 100), (130, 180, 255), (240, 240, 240), (0, 0, 0)),
    "green": ((10, 70, 20), (150, 235, 130), (250, 250, 90), (20, 20, 20)),
    "orange": ((110, 50, 0), (255, 190, 90), (255, 255, 255), (40, 20, 0)),
    "purple": ((60, 10, 80), (220, 150, 250), (120, 255, 200), (10, 0, 20)),
    "cyan": ((0, 70, 80), (130, 240, 240), (255, 120, 160), (0, 20, 30)),
    "yellow": ((100, 90, 0), (255, 250, 120), (200, 40, 40), (20, 20, 0)),
    "gray": ((40, 40, 40), (210, 210, 210), (250, 120, 40), (0, 0, 0)),
    "wood": ((90, 55, 20), (225, 180, 120), (255, 240, 200), (40, 20, 5)),
    "pink": ((120, 20, 70), (255, 170, 210), (90, 200, 255), (30, 0, 15)),
}

#: The texture names, one per palette.
TEXTURE_NAMES: tuple[str, ...] = tuple(PALETTES)


def _irregular_edges(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    widths = rng.uniform(0.6, 1.4, cells)
    edges = np.concatenate([[0.0], np.cumsum(widths)])
    return np.round(edges / edges[-1] * size).astype(int)


def generate_texture(
    palette: tuple[tuple[int, int, int], ...],
    *,
    rng: np.random.Generator,
    size: int = 256,
    cells: int = 6,
    shapes: int = 40,
) -> np.ndarray:
    """Draws one texture.

    Args:
        palette: (dark, light, accent, accent) RGB colours, 0..255.
        rng: the random generator (seeded by the caller).
        size: the image side, pixels.
        cells: the number of checkerboard cells along each side.
        shapes: the number of small accent rectangles and triangles.

    Returns:
        A (size, size, 3) uint8 RGB image.

    Raises:
        ValueError: if ``size`` or ``cells`` is not positive or the palette is short.
    """
    if size < 16 or cells < 1:
        raise ValueError(f"size, cells: expected size >= 16 and cells >= 1, got {size}, {cells}")
    if len(palette) < 4:
        raise ValueError(f"palette: expected 4 RGB colours, got {len(palette)}")
    dark, light, accent_a, accent_b = (np.array(c, dtype=float) for c in palette[:4])
    image = np.zeros((size, size, 3), dtype=np.uint8)
    xs = _irregular_edges(rng, size, cells)
    ys = _irregular_edges(rng, size, cells)
    for i in range(cells):
        for j in range(cells):
            base = dark if (i + j) % 2 == 0 else light
            shade = np.clip(base * rng.uniform(0.8, 1.2), 0, 255)
            image[ys[i] : ys[i + 1], xs[j] : xs[j + 1]] = shade.astype(np.uint8)
    cell = size / cells
    for k in range(shapes):
        color = tuple(int(c) for c in (accent_a if k % 2 == 0 else accent_b))
        centre = rng.uniform(0, size, 2)
        half = rng.uniform(0.12, 0.3) * cell
        if rng.uniform() < 0.5:
            p0 = np.round(centre - half).astype(int)
            p1 = np.round(centre + half).astype(int)
            cv2.rectangle(image, tuple(int(v) for v in p0), tuple(int(v) for v in p1), color, -1)
        else:
            angles = rng.uniform(0, 2 * np.pi) + np.array([0.0, 2.1, 4.2])
            points = centre + 1.3 * half * np.stack([np.cos(angles), np.sin(angles)], axis=1)
            cv2.fillConvexPoly(image, np.round(points).astype(np.int32), color)
    return image


def texture_path(name: str) -> Path:
    """The PNG file of a texture.

    Raises:
        ValueError: if ``name`` is not one of :data:`TEXTURE_NAMES`.
    """
    if name not in PALETTES:
        raise ValueError(f"name: unknown texture {name!r}, expected one of {list(TEXTURE_NAMES)}")
    return TEXTURE_DIR / f"{name}.png"


def texture_uri(name: str) -> str:
    """The absolute ``file://`` URI of a texture, for ``<drake:diffuse_map>``.

    Raises:
        ValueError: if ``name`` is unknown or its PNG has not been generated.
    """
    path = texture_path(name)
    if not path.is_file():
        raise ValueError(
            f"name: texture file {path} is missing; run `python -m diagrams.objects.make_textures`"
        )
    return path.as_uri()


def write_textures(
    directory: Path = TEXTURE_DIR, *, seed: int = TEXTURE_SEED, size: int = 256
) -> list[Path]:
    """Generates every palette's texture and saves it as PNG.

    Args:
        directory: the output folder (created if missing).
        seed: the random seed; the same seed gives the same files.
        size: the image side, pixels.

    Returns:
        The written paths.
    """
    directory.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths = []
    for name, palette in PALETTES.items():
        image = generate_texture(palette, rng=rng, size=size)
        path = directory / f"{name}.png"
        cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths
