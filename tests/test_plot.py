"""What the alignment figures draw: points, and lines only where the file says two points
are neighbours (an outline, a chain's trace, a mesh's edges), never in index order."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shapematch.io import read_points

pytest.importorskip("matplotlib")


def pdb_text(chains: dict[str, int], extra_per_residue: tuple[str, ...] = ("N", "C")) -> str:
    """Residues of ALA in each chain, each with CA and the ``extra`` atoms."""
    rng = np.random.default_rng(3)
    out, serial = [], 1
    for chain, residues in chains.items():
        for r in range(residues):
            for name in ("N", "CA", "C"):
                if name != "CA" and name not in extra_per_residue:
                    continue
                x, y, z = rng.uniform(-20, 20, 3)
                out.append(
                    f"ATOM  {serial:5d}  {name:<3s} ALA {chain}{r + 1:4d}    "
                    f"{x:8.3f}{y:8.3f}{z:8.3f}  1.00  0.00           {name[0]}"
                )
                serial += 1
        out.append("TER")
    return "\n".join([*out, "END"]) + "\n"


def test_pdb_trace_is_one_line_per_chain(tmp_path):
    pytest.importorskip("gemmi")
    path = tmp_path / "p.pdb"
    path.write_text(pdb_text({"A": 4, "B": 3}))
    pf = read_points(path)
    ca = pf.select("ca")
    assert len(ca) == 7
    # Consecutive CAs of a chain, and no line from A's last to B's first.
    assert pf.edges(ca).tolist() == [[0, 1], [1, 2], [2, 3], [4, 5], [5, 6]]


def test_mesh_edges_from_faces(tmp_path):
    obj = tmp_path / "m.obj"
    obj.write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 5 5 5\n"
        "f 1/1/1 2/2/2 3/3/3\nf -5 -3 -2\n"  # a triangle, then one by relative indices
    )
    pf = read_points(obj)
    every = np.arange(5)
    assert pf.edges(every).tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]
    # Of a subset, only edges with both ends drawn, as positions into the subset.
    assert pf.edges(np.array([0, 2, 3])).tolist() == [[0, 1], [0, 2], [1, 2]]


def test_ply_faces_give_edges(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    v = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], dtype=[(c, "f4") for c in "xyz"])
    f = np.array([([0, 1, 2],), ([0, 1, 3],)], dtype=[("vertex_indices", "i4", (3,))])
    path = tmp_path / "m.ply"
    plyfile.PlyData(
        [plyfile.PlyElement.describe(v, "vertex"), plyfile.PlyElement.describe(f, "face")]
    ).write(str(path))
    pf = read_points(path)
    assert pf.edges(np.arange(4)).tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3]]


def test_bare_points_have_no_edges(tmp_path):
    path = tmp_path / "p.txt"
    np.savetxt(path, np.random.default_rng(0).standard_normal((20, 3)))
    assert read_points(path).edges(np.arange(20)).shape == (0, 2)


def test_figure_draws_given_edges_only():
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from shapematch.plot import _draw

    rng = np.random.default_rng(1)
    s, t = rng.standard_normal((6, 3)), rng.standard_normal((6, 3))
    edges = np.array([[0, 1], [1, 2], [4, 5]])
    for given in (edges, np.zeros((0, 2), dtype=np.intp)):
        fig, ax = plt.subplots()
        _draw(ax, s, t, labels=("s", "t"), correspondences=False, edges=given, dims=(0, 2))
        assert len(ax.lines) == 0  # nothing joined in index order
        drawn = [c.get_segments() for c in ax.collections if isinstance(c, LineCollection)]
        assert len(drawn) == (2 if len(given) else 0)
        for segments, pts in zip(drawn, (t, s)):
            np.testing.assert_allclose(np.array(segments), pts[given][:, :, [0, 2]])
        plt.close(fig)


def test_align_plot_of_pdbs_draws_the_ca_trace(tmp_path):
    """`align --plot` on two all-atom PDB files: the figure's title says the CA trace is
    drawn; the fit and RMSD stay on every atom."""
    pytest.importorskip("gemmi")
    from shapematch.cli.align import plotted_atoms

    a, b = tmp_path / "a.pdb", tmp_path / "b.pdb"
    a.write_text(pdb_text({"A": 5, "B": 4}))
    b.write_text(pdb_text({"A": 5, "B": 4}))
    src, tgt = read_points(a), read_points(b)
    every = np.arange(27)
    s_plot, t_plot = plotted_atoms(src, tgt, "all", every, every)
    assert s_plot.tolist() == src.select("ca").tolist() == t_plot.tolist()
    assert plotted_atoms(src, tgt, "ca", every[:9], every[:9])[0].tolist() == list(range(9))
    fig = tmp_path / "f.png"
    p = subprocess.run(
        [sys.executable, "-m", "shapematch", "align", a, b, "--plot", fig, "--json"],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    assert Path(fig).stat().st_size > 10_000


def _gif_frames(path):
    from PIL import Image

    im = Image.open(path)
    out = []
    for k in range(im.n_frames):
        im.seek(k)
        out.append(np.asarray(im.convert("RGB")))
    return out


def test_animation_frames_progress_and_legend(tmp_path):
    from shapematch.plot import write_animation

    rng = np.random.default_rng(0)
    frames = [rng.uniform(0, 1, (40, 2)) + np.array([0, 0.1 * k]) for k in range(6)]
    calls = []
    out = write_animation(
        frames,
        [slice(0, 20), slice(20, 40)],
        tmp_path / "a.gif",
        colors=["#ff0000", "#0000ff"],
        view=(0, 1, 0, 2),
        ground=0.0,
        labels=("red", "blue"),
        times=[0.1 * k for k in range(6)],
        progress=lambda: calls.append(1),
    )
    images = _gif_frames(out)
    assert len(images) == 6 and len(calls) == 6  # progress covers every rendered frame
    for im in images:
        colours = {tuple(c) for c in im.reshape(-1, 3)}
        assert (255, 0, 0) in colours and (0, 0, 255) in colours
    # The bodies rise between frames: the red pixels' mean height moves up the image.
    red = [np.argwhere(np.all(im == (255, 0, 0), axis=-1))[:, 0].mean() for im in images]
    assert all(a > b for a, b in zip(red, red[1:]))


def test_3d_animation_shows_depth(tmp_path):
    """Of two equal particles, the one nearer the viewer is drawn larger and in full colour,
    the far one smaller and faded toward the background."""
    from shapematch.plot import project, write_animation

    near_far = np.array([[0.0, 0.5, 0.0], [0.0, 0.5, 0.0]])
    toward = project(np.array([[0.0, 0.0, 1.0]]), np.zeros(3))[1][0]
    assert toward > 0  # +z is toward the viewer in this view
    frames = [near_far + np.array([[0, 0, 1.0], [2.0, 0, -1.0]])]
    write_animation(frames, [slice(0, 1), slice(1, 2)], tmp_path / "d.gif", colors=["k", "k"])
    (im,) = _gif_frames(tmp_path / "d.gif")
    dark = im.sum(axis=-1) < 3 * 255
    near_pixels = np.count_nonzero(np.all(im == 0, axis=-1))
    far_pixels = np.count_nonzero(dark) - near_pixels
    assert near_pixels > far_pixels > 0
