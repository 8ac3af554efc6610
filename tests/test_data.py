"""python/shapematch/data/README.md says what the bundled shapes are and what the demo finds
on them; the numbers it states are the ones the code produces."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

import shapematch as sm
from shapematch._data import load_shape

ROOT = Path(__file__).resolve().parents[1]
TEXT = " ".join((ROOT / "python" / "shapematch" / "data" / "README.md").read_text().split())


def number(pattern: str) -> str:
    m = re.search(pattern, TEXT)
    assert m, f"data/README.md no longer says {pattern!r}"
    return m.group(1)


def test_placement_is_the_scripts():
    script = (ROOT / "scripts" / "make_shapes.py").read_text()
    angle = number(r"turned by ([\d.]+)°")
    scale = number(r"scaled by ([\d.]+)")
    offset = number(r"moved by (\([^)]*\))")
    assert f'"angle_degrees": {float(angle)}' in script
    assert f'"scale": {scale}' in script
    assert f'"offset": {offset}' in script


def test_demo_numbers():
    unicorn, lion = load_shape("unicorn"), load_shape("lion")
    rigid = sm.align(unicorn, lion)
    similar = sm.align(unicorn, lion, scale=True)
    for fit in (rigid, similar):
        r = fit.rotation
        angle = math.degrees(math.atan2(r[1, 0], r[0, 0]))
        assert f"{angle:.3f}" == number(r"rotation by (−?[\d.]+)°").replace("−", "-")
    assert f"{float(similar.scale):.6f}" == number(r"scale of ([\d.]+)")
    before = float(sm.rmsd(unicorn, lion, superpose=False))
    assert f"{before:.6f}" == number(r"RMSD going from ([\d.]+)")
    assert f"{float(rigid.rmsd):.6f}" == number(r"to ([\d.]+) \(rigid\)")
    assert f"{float(similar.rmsd):.6f}" == number(r"and ([\d.]+) \(similarity\)")


def test_inverse_placement_is_stated_correctly():
    angle = float(number(r"turned by ([\d.]+)°"))
    scale = float(number(r"scaled by ([\d.]+)"))
    inverse = number(r"inverse of that placement \(([^)]*)\)").replace("−", "-")
    inv_angle, inv_scale = (float(v.strip(" °")) for v in inverse.split(","))
    assert inv_angle == -angle
    assert inv_scale == pytest.approx(1 / scale)
