"""Regenerates the committed procedural textures under diagrams/models/textures/.

Run ``python -m diagrams.objects.make_textures``; the same seed writes the same
files (see ``diagrams.objects.textures``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from diagrams.objects.textures import TEXTURE_DIR, TEXTURE_SEED, write_textures


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: writes one PNG per palette and prints the paths."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=TEXTURE_DIR, help="output folder")
    parser.add_argument("--seed", type=int, default=TEXTURE_SEED, help="random seed")
    parser.add_argument("--size", type=int, default=256, help="image side in pixels")
    args = parser.parse_args(argv)
    for path in write_textures(args.out, seed=args.seed, size=args.size):
        print(path)


if __name__ == "__main__":
    main()
