"""Make the bundled 2D example shapes: the lion and unicorn faces of the Symbola font.

Reads the outlines of U+1F981 (LION FACE) and U+1F984 (UNICORN FACE) from Debian's
``fonts-symbola`` with fontTools and flattens them. The lion is drawn as separate mane
strokes, so each glyph is filled on a grid (even-odd rule), closed morphologically so that
the strokes merge, and its silhouette traced with marching squares. The silhouette is
resampled to the same number of points by arc length, starting at a landmark (the lowest
point, the chin) and running counter-clockwise, so that points with the same index
correspond. Writes ``python/shapematch/data/{lion,unicorn}.csv``. Run once by a developer:

    apt-get install fonts-symbola && pip install fonttools scipy scikit-image matplotlib
    python scripts/make_shapes.py [--font PATH] [--points N]

The font's author declares the fonts "free for any use; they may be opened, edited,
modified, regenerated, packaged and redistributed" (see data/README.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from fontTools.pens.basePen import BasePen
from fontTools.ttLib import TTFont

FONT = "/usr/share/fonts/truetype/ancient-scripts/Symbola_hint.ttf"
OUT = Path(__file__).resolve().parent.parent / "python" / "shapematch" / "data"
GLYPHS = {"lion": 0x1F981, "unicorn": 0x1F984}
# Where the unicorn stands in the scene, as in the seed's Figure 7.2: beside the lion,
# turned and smaller, so that the demo has a rotation, a translation and a scale to find.
UNICORN_PLACEMENT = {"angle_degrees": 35.0, "scale": 0.8, "offset": (1.4, 0.3)}


class FlattenPen(BasePen):
    """Collects each contour as a polyline, sampling curves at 16 points per segment."""

    def __init__(self, glyph_set):
        super().__init__(glyph_set)
        self.contours: list[list[tuple[float, float]]] = []

    def _moveTo(self, p):
        self.contours.append([p])

    def _lineTo(self, p):
        self.contours[-1].append(p)

    def _curveToOne(self, p1, p2, p3):
        p0 = np.array(self.contours[-1][-1])
        for t in np.linspace(0, 1, 17)[1:]:
            q = ((1 - t) ** 3) * p0 + 3 * (1 - t) ** 2 * t * np.array(p1)
            q = q + 3 * (1 - t) * t**2 * np.array(p2) + t**3 * np.array(p3)
            self.contours[-1].append(tuple(q))

    def _qCurveToOne(self, p1, p2):
        p0 = np.array(self.contours[-1][-1])
        for t in np.linspace(0, 1, 17)[1:]:
            q = (1 - t) ** 2 * p0 + 2 * (1 - t) * t * np.array(p1) + t**2 * np.array(p2)
            self.contours[-1].append(tuple(q))


def area(c: np.ndarray) -> float:
    x, y = c[:, 0], c[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def silhouette(font: TTFont, codepoint: int, grid: int = 400) -> np.ndarray:
    """The outer boundary of the filled glyph, in font units, counter-clockwise."""
    from matplotlib.path import Path as MplPath
    from scipy import ndimage
    from skimage import measure

    gs = font.getGlyphSet()
    pen = FlattenPen(gs)
    gs[font.getBestCmap()[codepoint]].draw(pen)
    contours = [np.array(c, dtype=float) for c in pen.contours if len(c) > 2]
    pts = np.vstack(contours)
    lo, hi = pts.min(0), pts.max(0)
    step = (hi - lo).max() / (grid - 40)
    origin = lo - 20 * step
    xs = origin[0] + step * np.arange(grid)
    ys = origin[1] + step * np.arange(grid)
    centres = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    filled = np.zeros(len(centres), dtype=bool)
    for c in contours:
        filled ^= MplPath(c).contains_points(centres)
    mask = filled.reshape(grid, grid)
    mask = ndimage.binary_closing(mask, structure=np.ones((3, 3)), iterations=12)
    mask = ndimage.binary_fill_holes(mask)
    boundary = max(measure.find_contours(mask.astype(float), 0.5), key=len)
    c = origin + step * boundary[:, ::-1]  # (row, col) -> (x, y)
    if area(c) < 0:
        c = c[::-1]
    return c


def resample(c: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced by arc length, starting at the lowest point (the chin)."""
    start = int(np.argmin(c[:, 1]))
    c = np.roll(c, -start, axis=0)
    closed = np.vstack([c, c[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    targets = np.linspace(0, s[-1], n, endpoint=False)
    return np.column_stack([np.interp(targets, s, closed[:, k]) for k in range(2)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--font", default=FONT)
    parser.add_argument("--points", type=int, default=96)
    args = parser.parse_args()
    font = TTFont(args.font)
    OUT.mkdir(parents=True, exist_ok=True)
    for name, cp in GLYPHS.items():
        pts = resample(silhouette(font, cp), args.points) / font["head"].unitsPerEm
        if name == "unicorn":
            a = np.radians(UNICORN_PLACEMENT["angle_degrees"])
            rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            pts = UNICORN_PLACEMENT["scale"] * pts @ rot.T + UNICORN_PLACEMENT["offset"]
        header = f"# {name}: silhouette of U+{cp:04X} in Symbola, {args.points} points; x y"
        np.savetxt(OUT / f"{name}.csv", pts, fmt="%.6f", header=header[2:], comments="# ")
        print(f"wrote {OUT / f'{name}.csv'} ({len(pts)} points)")


if __name__ == "__main__":
    main()
