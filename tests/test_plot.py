"""Figures (kinegrasp_cli.plot) and ``kinegrasp show``.

Most tests draw *synthetic* results files: a hand at a hand-made configuration near the object,
written with store.write_results (no solve).  The grasp is not feasible; drawing does not care.
One slow test draws a real Example 1 solve.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from helpers import example1, example2
from typer.testing import CliRunner

from kinegrasp_cli import plot, store
from kinegrasp_cli.cli import app, stored_problem
from kinegrasp_cli.config import dump_problem
from kinegrasp_cli.hand import HandModel
from kinegrasp_cli.shapes import make_surface
from kinegrasp_cli.specs import OutputSpec

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t
    return X


def synthetic_results(path: Path, spec, n_solutions: int = 3) -> Path:
    """A results file with ``n_solutions`` hand-made grasps: the hand at (perturbed) neutral
    configurations, placed so that its fingertips' centroid sits at the object's centre plus
    its size; contacts at the radial projections of the fingertips on the surface."""
    hand = HandModel(spec.hand, planar=spec.planar)
    surface = make_surface(spec.object)
    m, n = hand.m, hand.n_fingers
    rng = np.random.default_rng(0)
    L = spec.object.size
    rows: dict[str, list] = {k: [] for k in (
        "objective", "max_violation", "restart", "q_touch", "q_grasp", "q_ref", "palm_pose",
        "gamma", "contact_points", "contact_normals", "fingertip_points_grasp",
        "contact_wrenches", "joint_torques")}
    for k in range(n_solutions):
        lo = np.where(np.isfinite(hand.lower), hand.lower, -1.0)
        hi = np.where(np.isfinite(hand.upper), hand.upper, 1.0)
        q_t = np.clip(hand.neutral() + 0.1 * (hi - lo) * rng.uniform(-1, 1, m), lo, hi)
        q_g = q_t + 0.03
        q_r = q_t + 0.3
        tips = hand.contact_points(q_t)
        if spec.planar:
            th = rng.uniform(-0.5, 0.5)
            R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
        else:
            R = np.eye(3)
        t = -R @ tips.mean(axis=0) + np.array([0.0, 0.2 * L, 0.0])
        X = _pose(R, t)
        world = tips @ R.T + t
        p = surface.radial_projection(np.where(np.abs(world) < 1e-9, 1e-9, world))
        g = surface.gamma_from_point(p)
        normals = surface.normals(g)
        force = 0.3 * normals + 0.05 * rng.standard_normal((n, 3)) * (
            np.array([1, 1, 0]) if spec.planar else 1)
        wrench = np.concatenate([force, np.cross(p, force)], axis=1)
        gamma = np.full((n, 2), np.nan)
        gamma[:, : surface.dim] = g
        tips_g = hand.contact_points(q_g) @ R.T + t
        for key, value in (("objective", 0.01 * (k + 1)), ("max_violation", 1e-9),
                           ("restart", k), ("q_touch", q_t), ("q_grasp", q_g), ("q_ref", q_r),
                           ("palm_pose", X), ("gamma", gamma), ("contact_points", p),
                           ("contact_normals", normals), ("fingertip_points_grasp", tips_g),
                           ("contact_wrenches", wrench),
                           ("joint_torques", 0.01 * (q_r - q_g) / 0.3)):
            rows[key].append(value)
    sols = {k: np.asarray(v) for k, v in rows.items()}
    store.write_results(
        path, problem_yaml=dump_problem(spec), urdf_text=hand.urdf_text,
        joint_names=list(hand.joint_names), finger_links=list(hand.finger_links),
        contact_points_local=hand.contact_points_local,
        contact_normals_local=hand.contact_normals_local, solutions=sols,
        restarts={"status": np.zeros(n_solutions, dtype=int),
                  "message": np.array(["synthetic"] * n_solutions)},
        status_names=["converged"], seed_entropy=0, command="test")
    return path


@pytest.fixture(scope="module")
def planar_file(tmp_path_factory) -> Path:
    return synthetic_results(tmp_path_factory.mktemp("plot") / "planar.h5", example1())


@pytest.fixture(scope="module")
def spatial_file(tmp_path_factory) -> Path:
    return synthetic_results(tmp_path_factory.mktemp("plot") / "spatial.h5", example2())


def _load(path: Path):
    res = store.read_results(path)
    return res, stored_problem(res)


def assert_png(path: Path, min_kb: float = 20.0) -> np.ndarray:
    """A real, non-trivial PNG: signature, size, and more than one colour."""
    import matplotlib.image as mpimg

    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > min_kb * 1024, f"{path}: only {len(data)} bytes"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300
    assert float(img[..., :3].std()) > 0.02  # not a single colour
    return img


def assert_svg(path: Path) -> None:
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg")
    paths = [e for e in root.iter() if e.tag.endswith("path")]
    assert len(paths) > 20


def assert_html(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    assert text.lstrip().lower().startswith("<html") or "<!doctype html" in text[:100].lower()
    assert "plotly" in text.lower()
    assert len(text) > 1_000_000  # plotly.js inline: works offline
    assert "cdn.plot.ly" not in text[:20000]


# ------------------------------------------------------------------------------ scene


def test_scene_planar(planar_file):
    res, spec = _load(planar_file)
    s = plot.scene_from_results(res, spec, rank=1)
    assert s.planar and s.rank == 1 and s.restart == 1
    assert set(s.fingers) == {"touch", "grasp", "ref"}
    for name in s.fingers:
        assert len(s.fingers[name]) == 2
        for poly, jt in zip(s.fingers[name], s.joints[name]):
            assert poly.shape == (len(jt) + 1, 3)
            assert np.allclose(poly[:, 2], 0.0)
    # the touching polyline ends at the fingertip of q^t, in mm, in the world frame
    hand = HandModel(spec.hand, planar=True)
    X = res.solutions["palm_pose"][1]
    tip = hand.contact_points(res.solutions["q_touch"][1]) @ X[:3, :3].T + X[:3, 3]
    assert np.allclose(s.fingers["touch"][0][-1], 1e3 * tip[0])
    assert s.palm.shape == (2, 3)  # a segment between the finger bases
    assert np.allclose(s.normal_forces, np.einsum("ij,ij->i", s.forces, s.contact_normals))


def test_scene_spatial(spatial_file):
    res, spec = _load(spatial_file)
    s = plot.scene_from_results(res, spec)
    assert not s.planar and len(s.finger_names) == 3
    assert s.object_outline.shape[0] == 3 and s.object_outline.ndim == 3
    assert len(s.palm) >= 3
    text = plot.caption(s)
    assert "max violation" in text and "thumb" in text and "τ" in text
    views = plot.view_angles(s)
    assert len(views) == 3 and all(-15 <= el <= 65 for el, _, _ in views)


def test_cone_surface_half_angle():
    m = np.array([0.0, 0.0, 1.0])
    grid = plot.cone_surface(np.zeros(3), m, 0.5, 2.0, segments=16)
    rim = grid[:, 1].T
    assert np.allclose(np.linalg.norm(rim, axis=1), 2.0)  # slant length
    ang = np.arctan2(np.linalg.norm(rim[:, :2], axis=1), rim[:, 2])
    assert np.allclose(ang, np.arctan(0.5))


def test_bad_rank(planar_file):
    res, spec = _load(planar_file)
    with pytest.raises(Exception, match="expected 0..2"):
        plot.scene_from_results(res, spec, rank=3)


# ------------------------------------------------------------------------------ figures


def test_planar_png(planar_file, tmp_path):
    res, spec = _load(planar_file)
    out = plot.draw_results(res, spec, tmp_path / "p.png")
    img = assert_png(out)
    # the paper's colour code is in the picture: touching black and grasping green pixels
    rgb = img[..., :3]
    assert np.any(np.all(rgb < 0.1, axis=-1))
    green = np.array([0x1a, 0x96, 0x41]) / 255
    assert np.any(np.all(np.abs(rgb - green) < 0.05, axis=-1))


def test_planar_svg_and_pdf(planar_file, tmp_path):
    res, spec = _load(planar_file)
    assert_svg(plot.draw_results(res, spec, tmp_path / "p.svg"))
    pdf = plot.draw_results(res, spec, tmp_path / "p.pdf")
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 10_000


def test_spatial_png_three_views(spatial_file, tmp_path):
    res, spec = _load(spatial_file)
    img = assert_png(plot.draw_results(res, spec, tmp_path / "s.png"))
    assert img.shape[1] > 1.5 * img.shape[0]  # views side by side (and a caption under)


def test_small_multiples(planar_file, spatial_file, tmp_path):
    for f, name in ((planar_file, "pa.png"), (spatial_file, "sa.png")):
        res, spec = _load(f)
        img = assert_png(plot.draw_results(res, spec, tmp_path / name, count=5))  # 3 stored
        assert img.shape[1] > img.shape[0]


def test_html(planar_file, spatial_file, tmp_path):
    for f, name in ((planar_file, "p.html"), (spatial_file, "s.html")):
        res, spec = _load(f)
        out = plot.write_html(res, spec, tmp_path / name)
        assert_html(out)
    text = (tmp_path / "s.html").read_text(encoding="utf-8")
    assert "mesh3d" in text and "scatter3d" in text


# ------------------------------------------------------------------------------ readability


def _close_contacts(path: Path, src: Path, gap: float = 0.4e-3) -> Path:
    """A copy of ``src`` whose last finger touches ``gap`` [m] from the one before it (Example
    2's index and middle were 0.4 mm apart): their labels must merge or move apart."""
    import shutil

    shutil.copy(src, path)
    import h5py

    with h5py.File(path, "r+") as f:
        p = f["solutions/contact_points"][...]
        m = f["solutions/contact_normals"][...]
        p[:, -1] = p[:, -2] + gap * np.cross(m[:, -2], [0.0, 0.0, 1.0]) / max(
            np.linalg.norm(np.cross(m[0, -2], [0.0, 0.0, 1.0])), 1e-9)
        m[:, -1] = m[:, -2]
        f["solutions/contact_points"][...] = p
        f["solutions/contact_normals"][...] = m
    return path


@pytest.fixture(scope="module")
def close_file(spatial_file, tmp_path_factory) -> Path:
    return _close_contacts(tmp_path_factory.mktemp("plot") / "close.h5", spatial_file)


@pytest.mark.parametrize("which,count", [("planar", None), ("spatial", None), ("close", None),
                                         ("planar", 3), ("spatial", 3)])
def test_png_texts_never_overlap(which, count, planar_file, spatial_file, close_file):
    """Issue 26: finger labels printed over each other ("nmiddle"), edge-on axis ticks piled
    up and ran into the next panel, axis labels overlapped the palm frame's labels."""
    import matplotlib.pyplot as plt

    f = {"planar": planar_file, "spatial": spatial_file, "close": close_file}[which]
    res, spec = _load(f)
    fig = plot.figure_results(res, spec, count=count)
    try:
        texts = [t.get_text() for t in plot.drawn_texts(fig)]
        assert plot.overlapping_texts(fig) == []
        if count is None:
            assert any(t.startswith("force scale: ") and t.endswith(" N") for t in texts)
            for name in ("$x_H$", "$y_H$"):
                assert name in texts
            names = HandModel(spec.hand, planar=spec.planar).finger_names
            for n in names:  # each finger named, alone or in a merged label
                assert any(n in t.split(" + ") for t in texts), (n, texts)
        if which == "close":
            assert "index + middle" in texts
    finally:
        plt.close(fig)


def test_label_groups_merge_close_contacts(spatial_file):
    res, spec = _load(spatial_file)
    s = plot.scene_from_results(res, spec)
    pts = np.array([[0.0, 0.0], [5.0, 0.0], [5.3, 0.2]])
    assert plot.label_groups(s, pts, size=1.0) == [[0], [1, 2]]
    assert plot.label_groups(s, pts, size=0.1) == [[0], [1], [2]]
    assert plot.label_groups(s, pts, size=10.0) == [[0, 1, 2]]


def test_force_reference_is_round(planar_file):
    res, spec = _load(planar_file)
    s = plot.scene_from_results(res, spec)
    ref, length = plot.force_reference(s)
    fmax = float(np.max(np.linalg.norm(s.forces, axis=1)))
    assert ref <= fmax and ref > fmax / 5
    mant = ref / 10 ** np.floor(np.log10(ref))
    assert np.isclose(mant, 1) or np.isclose(mant, 2) or np.isclose(mant, 5)
    assert np.isclose(length, ref * 0.6 * s.L / fmax)  # drawn at the forces' scale


def test_caption_deflection_and_wrapping(spatial_file):
    res, spec = _load(spatial_file)
    s = plot.scene_from_results(res, spec)
    d = np.linalg.norm(s.displacements, axis=1)
    inside = s._replace(fingertips_grasp=s.fingertips_touch + 0.05 * s.L * s.contact_normals)
    assert plot.enters_object(inside)
    text = plot.caption(inside, width=60)
    assert "contact-spring deflection |x^g − x^t| [mm]" in text and "by design" in text
    assert f"thumb {0.05 * s.L:.3g}" in text
    outside = s._replace(fingertips_grasp=s.fingertips_touch - 0.05 * s.L * s.contact_normals)
    assert not plot.enters_object(outside)
    assert "fingertip displacement |x^g − x^t| [mm]" in plot.caption(outside)
    assert f"{d[0]:.3g}" in plot.caption(s)
    # a finger's torques are never split over two lines (the τ line wrapped mid-finger)
    for line in plot.caption(s, width=40).splitlines():
        assert line.count("(") == line.count(")"), line


def test_caption_replay(planar_file):
    res, spec = _load(planar_file)
    s = plot.scene_from_results(res, spec)
    cols = {"rank": np.array([0, 1]), "held": np.array([True, False]),
            "push_translation": np.array([[0.01, 0.03], [0.2, 0.1]]),
            "push_rotation": np.array([[0.01, 0.02], [0.1, 0.1]]),
            "push_directions": np.array(["+x", "-x"], dtype=object),
            "contact_forces": 1.1 * np.asarray(res.solutions["contact_wrenches"])[:2, :, :3],
            "force_error": np.array([0.1, 0.2]), "drift_translation": np.array([0.0, 0.01])}
    replays = plot.replays_from_simulation(cols, {}, L=spec.object.size)
    assert set(replays) == {0, 1}
    r = replays[0]
    assert r.held and r.push_direction == "-x"
    assert np.isclose(r.push_translation, 0.03 * spec.object.size * 1e3)
    text = plot.caption(s._replace(replay=r, held=True))
    assert "HELD" in text and "worst push displacement" in text and "(push -x)" in text
    assert "settled forces" not in text
    text = plot.caption(s._replace(replay=r, held=True, simulated=True))
    assert "settled forces (dashed)" in text and "no settled configuration" in text


def _html_figure(path: Path, **kw):
    res, spec = _load(path)
    return plot.figure_html(plot.scene_from_results(res, spec)._replace(**kw))


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_html_parity(which, planar_file, spatial_file, tmp_path):
    """Issue 26: the HTML lacked finger labels and the palm frame, its forces were layout
    annotations (no legend toggle), its hover had no units, the page no <title>."""
    f = planar_file if which == "planar" else spatial_file
    fig = _html_figure(f)
    assert not fig.layout.annotations  # everything is a trace
    groups = {t.legendgroup for t in fig.data if t.legendgroup}
    assert {"touch", "grasp", "ref", "force", "cone", "frame", "labels", "scale",
            "tip"} <= groups
    shown = {t.name for t in fig.data if t.showlegend is not False}
    assert {"touching q<sup>t</sup>", "grasping q<sup>g</sup>", "reference q<sup>r</sup>",
            "contact force on object", "palm frame H", "finger names"} <= shown
    texts = [str(x) for t in fig.data if getattr(t, "text", None) is not None
             for x in np.atleast_1d(t.text)]
    res, spec = _load(f)
    for n in HandModel(spec.hand, planar=spec.planar).finger_names:
        assert any(n in t.split(" + ") for t in texts)
    assert any("<sub>H</sub>" in t for t in texts)
    hover = [t.hovertemplate for t in fig.data if getattr(t, "hovertemplate", None)]
    assert hover and all("mm" in h for h in hover if "%{x" in h)
    assert any(" N" in str(t.text) for t in fig.data if t.legendgroup == "force")
    colors = {t.name: getattr(t, "color", None) or t.line.color for t in fig.data
              if t.name in ("object", "palm")}
    assert colors.get("palm") == plot.COLORS["palm"] != plot.COLORS["object"]
    out = plot.write_html(res, spec, tmp_path / "p.html")
    text = out.read_text(encoding="utf-8")
    assert "<title>kinegrasp · " in text[:3000]
    assert "mm" in text and "contact force on object" in text


def test_no_temporary_files_left(planar_file, tmp_path):
    res, spec = _load(planar_file)
    plot.draw_results(res, spec, tmp_path / "p.png")
    plot.write_html(res, spec, tmp_path / "p.html")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.html", "p.png"]


# ------------------------------------------------------------------------------ sweeps


def _index(path: Path, keys: dict[str, list], seed: int = 0) -> Path:
    import itertools

    rng = np.random.default_rng(seed)
    combos = list(itertools.product(*keys.values()))
    P = len(combos)
    feasible = rng.integers(0, 9, P)
    feasible[0] = 0
    cols: dict[str, np.ndarray] = {"point": np.arange(P)}
    for i, k in enumerate(keys):
        vals = [c[i] for c in combos]
        cols[k] = np.array(vals, dtype=str if isinstance(vals[0], str) else float)
    best = np.where(feasible > 0, rng.uniform(0.001, 0.01, P), np.nan)
    force = np.where(feasible > 0, rng.uniform(0.1, 1.0, P), np.nan)
    cols.update(restarts=np.full(P, 8), feasible=feasible, best_objective=best,
                median_wall_time=rng.uniform(0.1, 1.0, P), mean_normal_force=force,
                file=np.array([f"point-{p:04d}.h5" for p in range(P)]))
    store.write_index(path, cols, {"name": "test-sweep", "objective": "joint_energy"})
    return path


@pytest.mark.parametrize("keys", [
    {"contacts.friction": [0.1, 0.25, 0.5, 1.0]},
    {"hand.stiffness": ["0.4,0.3", "0.2,0.1", "0.1,0.1"]},
    {"contacts.friction": [0.1, 0.25, 0.5], "hand.stiffness": [0.01, 0.02]},
    {"contacts.friction": [0.1, 0.5], "hand.stiffness": [0.01, 0.02],
     "contacts.stiffness": ["100,100", "200,200"]},
    {"a.b": [1.0, 2.0, 3.0], "c.d": [1.0, 2.0, 3.0], "e.f": [1.0, 2.0, 3.0], "g.h": [1.0, 2.0]},
], ids=["one-key", "one-label-key", "two-keys", "three-keys", "four-keys-table"])
def test_plot_sweep(tmp_path, keys):
    idx = store.read_index(_index(tmp_path / "index.h5", keys))
    assert plot.sweep_keys(idx) == list(keys)
    assert_png(plot.plot_sweep(idx, tmp_path / "sweep.png"), min_kb=10)


def test_file_kind(planar_file, tmp_path):
    assert store.file_kind(planar_file) == "results"
    assert store.file_kind(_index(tmp_path / "i.h5", {"x.y": [1.0, 2.0]})) == "sweep-index"
    assert store.file_kind(tmp_path / "missing.h5") == "unknown"
    (tmp_path / "text.h5").write_text("not hdf5")
    assert store.file_kind(tmp_path / "text.h5") == "unknown"


# ------------------------------------------------------------------------------ CLI


def test_cli_show(planar_file, tmp_path):
    out, html = tmp_path / "f.png", tmp_path / "f.html"
    r = CliRunner().invoke(app, ["show", str(planar_file), "-o", str(out), "--rank", "2",
                                 "--html", str(html)])
    assert r.exit_code == 0, r.output
    assert_png(out)
    assert_html(html)
    r = CliRunner().invoke(app, ["show", str(planar_file), "-o", str(tmp_path / "a.svg"),
                                 "--all", "3"])
    assert r.exit_code == 0, r.output
    assert_svg(tmp_path / "a.svg")


def test_cli_show_html_without_figure(spatial_file, tmp_path):
    """Issue 26: ``show --html X.html`` failed with "Missing option '-o'"."""
    r = CliRunner().invoke(app, ["show", str(spatial_file), "--html", str(tmp_path / "s.html")])
    assert r.exit_code == 0, r.output
    assert_html(tmp_path / "s.html")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.html"]
    r = CliRunner().invoke(app, ["show", str(spatial_file)])
    assert r.exit_code == 2
    assert "-o/--html: expected a figure file (-o FIG.png), an HTML file" in r.output


def _with_simulation(src: Path, dst: Path, settled_configuration: bool = True) -> Path:
    """``src`` with a synthetic /simulation group (every row replayed, row 0 held); without
    ``settled_configuration`` as written before q_settled and object_pose were stored."""
    res = store.read_results(src)
    n = res.n_solutions
    forces = np.asarray(res.solutions["contact_wrenches"])[:, :, :3]
    cols = {"rank": np.arange(n), "held": np.array([True] + [False] * (n - 1)),
            "stable": np.ones(n, bool), "contacts": np.full(n, forces.shape[1]),
            "drift_translation": np.full(n, 0.001), "drift_rotation": np.zeros(n),
            "joint_error": np.zeros(n), "force_error": np.full(n, 0.05),
            "contact_forces": 0.9 * forces,
            "push_translation": np.tile([0.002, 0.004], (n, 1)),
            "push_rotation": np.tile([0.001, 0.003], (n, 1)),
            "gravity_translation": np.zeros((n, 0)), "gravity_rotation": np.zeros((n, 0)),
            "wall_time": np.ones(n),
            "push_directions": np.array(["+x", "+y"], dtype=object),
            "gravity_directions": np.array([], dtype=object)}
    if settled_configuration:
        cols["q_settled"] = np.asarray(res.solutions["q_grasp"]) + 0.05
        pose = np.tile(np.eye(4), (n, 1, 1))
        pose[:, :3, 3] = 0.001
        cols["object_pose"] = pose
    store.write_simulation(src, dst, cols, {"push": 0.5})
    return dst


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_cli_show_simulated(which, planar_file, spatial_file, tmp_path):
    src = planar_file if which == "planar" else spatial_file
    # the planar file as written before the settled configuration was stored
    f = _with_simulation(src, tmp_path / "sim.h5", settled_configuration=which == "spatial")
    out, html = tmp_path / "s.png", tmp_path / "s.html"
    r = CliRunner().invoke(app, ["show", str(f), "-o", str(out), "--html", str(html),
                                 "--simulated"])
    assert r.exit_code == 0, r.output
    assert_png(out)
    text = html.read_text(encoding="utf-8")
    assert "settled force (MuJoCo)" in text and "worst push displacement" in text
    res, spec = _load(f)
    import matplotlib.pyplot as plt

    replays = plot.replays_from_simulation(*store.read_simulation(f), spec.object.size)
    fig = plot.figure_results(res, spec, replays=replays, simulated=True)
    try:
        assert plot.overlapping_texts(fig) == []
        texts = " ".join(t.get_text() for t in plot.drawn_texts(fig))
        assert "HELD" in texts and "settled force (MuJoCo)" in texts  # caption, legend
        if which == "spatial":
            assert "settled hand (MuJoCo)" in texts and "settled object's frame" in texts
        else:
            assert "settled forces (dashed)" in texts and "no settled configuration" in texts
    finally:
        plt.close(fig)
    s = plot.with_replay(plot.scene_from_results(res, spec), None, replays, True,
                          HandModel(spec.hand, planar=spec.planar))
    if which == "spatial":  # the settled hand, in the settled object's frame [mm]
        assert s.settled_fingers is not None
        assert len(s.settled_fingers) == len(s.finger_names)
        assert all(p.shape == q.shape for p, q in zip(s.settled_fingers,
                                                      s.fingers["grasp"]))
        assert "settled hand (MuJoCo)" in text
    else:
        assert s.settled_fingers is None
    # without --simulated: the held flag and the worst push, no settled forces
    r = CliRunner().invoke(app, ["show", str(f), "--html", str(html)])
    assert r.exit_code == 0, r.output
    text = html.read_text(encoding="utf-8")
    assert "HELD" in text and "worst push displacement" in text
    assert "settled force (MuJoCo)" not in text


def test_cli_show_simulated_needs_a_replay(planar_file, tmp_path):
    r = CliRunner().invoke(app, ["show", str(planar_file), "-o", str(tmp_path / "s.png"),
                                 "--simulated"])
    assert r.exit_code == 2
    assert "--simulated: expected a results file with a /simulation group" in r.output


def test_cli_show_spatial(spatial_file, tmp_path):
    r = CliRunner().invoke(app, ["show", str(spatial_file), "-o", str(tmp_path / "s.png")])
    assert r.exit_code == 0, r.output
    assert_png(tmp_path / "s.png")


def test_cli_show_index(tmp_path):
    index = _index(tmp_path / "index.h5", {"contacts.friction": [0.1, 0.5],
                                           "hand.stiffness": [0.01, 0.02, 0.04]})
    r = CliRunner().invoke(app, ["show", str(index), "-o", str(tmp_path / "sweep.png")])
    assert r.exit_code == 0, r.output
    assert_png(tmp_path / "sweep.png", min_kb=10)


def test_cli_show_index_rejects_solution_options(tmp_path):
    index = _index(tmp_path / "index.h5", {"contacts.friction": [0.1, 0.5]})
    r = CliRunner().invoke(app, ["show", str(index), "-o", str(tmp_path / "s.png"),
                                 "--html", str(tmp_path / "s.html")])
    assert r.exit_code == 2
    assert "--html: expected only with a results file, got a sweep index" in r.output
    assert not (tmp_path / "s.png").exists()


def test_cli_show_rank_out_of_range(planar_file, tmp_path):
    r = CliRunner().invoke(app, ["show", str(planar_file), "-o", str(tmp_path / "s.png"),
                                 "--rank", "7"])
    assert r.exit_code == 2
    assert "--rank: expected a rank in 0..2" in r.output


# ------------------------------------------------------------------------------ real solve


@pytest.mark.slow
def test_real_example1_solve(tmp_path):
    from kinegrasp_cli.jobs import solve_problem

    spec = example1(tau_lower=0.005, restarts=4, workers=1)
    spec = dataclasses.replace(spec, output=OutputSpec(str(tmp_path / "ex1.h5"), keep=4))
    solve_problem(spec)
    res, stored = _load(tmp_path / "ex1.h5")
    if res.n_solutions == 0:
        pytest.skip("the 4 restarts found no feasible grasp: nothing to draw")
    assert_png(plot.draw_results(res, stored, tmp_path / "ex1.png"))
    assert_html(plot.write_html(res, stored, tmp_path / "ex1.html"))


def test_sweep_keys_leave_out_constant_overrides():
    """A one-value grid key (e.g. solver.restarts: [8]) is an override, not an axis."""
    from kinegrasp_cli.plot import sweep_keys
    from kinegrasp_cli.store import Index

    cols = {"point": np.arange(4), "solver.restarts": np.full(4, 8.0),
            "contacts.friction": np.array([0.3, 0.3, 0.5, 0.5]),
            "contacts.stiffness": np.array(["50,50", "100,100", "50,50", "100,100"], dtype=object),
            "restarts": np.full(4, 8), "feasible": np.array([0, 7, 0, 7]),
            "best_objective": np.array([np.nan, 0.01, np.nan, 0.01]),
            "median_wall_time": np.full(4, 0.1), "mean_normal_force": np.full(4, 0.5),
            "file": np.array(["0000.h5", "0001.h5", "0002.h5", "0003.h5"], dtype=object)}
    assert sweep_keys(Index(cols, {})) == ["contacts.friction", "contacts.stiffness"]


# --------------------------------------------------------------------------------------------
# The hand's collision shapes (hand.geometry, docs/volumes.md)


def with_geometry(spec, **geometry):
    from kinegrasp_cli.specs import GeometrySpec

    return dataclasses.replace(spec, hand=dataclasses.replace(
        spec.hand, geometry=GeometrySpec(**geometry)))


@pytest.fixture(scope="module")
def shapes_files(tmp_path_factory) -> dict[str, Path]:
    """Synthetic results of the shipped hands with their URDF capsules: planar_2f (one per
    phalanx, no palm shapes) and the SAH (three per finger, four on the palm)."""
    d = tmp_path_factory.mktemp("shapes")
    return {"planar": synthetic_results(d / "planar.h5", with_geometry(example1(), urdf=True)),
            "spatial": synthetic_results(d / "spatial.h5", with_geometry(example2(), urdf=True))}


def _shape_counts(res, spec) -> tuple[int, int]:
    shapes = HandModel(spec.hand, planar=spec.planar).shapes
    return sum(sh.finger >= 0 for sh in shapes), sum(sh.finger < 0 for sh in shapes)


def _gids(fig) -> list[str]:
    return [str(a.get_gid()) for ax in fig.axes for a in ax.get_children()
            if str(a.get_gid()).startswith("shape:")]


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_shapes_are_drawn_in_every_configuration(which, shapes_files, planar_file,
                                                 spatial_file):
    import matplotlib.pyplot as plt

    res, spec = _load(shapes_files[which])
    fingers, palm = _shape_counts(res, spec)
    assert fingers > 0 and (palm > 0) == (which == "spatial")
    fig = plot.figure_results(res, spec)
    try:
        gids = _gids(fig)
        views = sum(getattr(ax, "name", "") == "3d" for ax in fig.axes) or 1
        for config in plot.CONFIGS:  # each configuration's finger shapes, in every view
            assert gids.count(f"shape:{config}") == fingers * views
        assert gids.count("shape:palm") == palm * views  # the palm's once: it does not move
        assert plot.overlapping_texts(fig) == []
        texts = " ".join(t.get_text() for t in plot.drawn_texts(fig))
        assert "collision shapes" in texts
    finally:
        plt.close(fig)
    # a file without shapes draws none, as before
    res0, spec0 = _load(planar_file if which == "planar" else spatial_file)
    assert plot.scene_from_results(res0, spec0).shapes is None
    fig = plot.figure_results(res0, spec0)
    try:
        assert _gids(fig) == []
        assert "collision shapes" not in " ".join(t.get_text() for t in plot.drawn_texts(fig))
    finally:
        plt.close(fig)


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_html_shapes_per_configuration(which, shapes_files, planar_file, spatial_file):
    res, spec = _load(shapes_files[which])
    fingers, palm = _shape_counts(res, spec)
    fig = plot.figure_html(plot.scene_from_results(res, spec))
    groups = [t.legendgroup for t in fig.data if str(t.legendgroup).startswith("shapes_")]
    for config in plot.CONFIGS:
        assert groups.count(f"shapes_{config}") == fingers
    assert groups.count("shapes_palm") == palm
    kinds = {type(t).__name__ for t in fig.data if str(t.legendgroup).startswith("shapes_")}
    assert kinds == ({"Scatter"} if which == "planar" else {"Mesh3d"})
    res0, spec0 = _load(planar_file if which == "planar" else spatial_file)
    fig0 = plot.figure_html(plot.scene_from_results(res0, spec0))
    assert not [t for t in fig0.data if str(t.legendgroup).startswith("shapes_")]


def test_scene_shapes_follow_the_hand(shapes_files):
    """The scene's shapes are HandModel's segment ends in each configuration, world [mm]."""
    res, spec = _load(shapes_files["spatial"])
    s = plot.scene_from_results(res, spec, rank=1)
    hand = HandModel(spec.hand, planar=spec.planar)
    X = res.solutions["palm_pose"][1]
    for config, key in (("touch", "q_touch"), ("grasp", "q_grasp"), ("ref", "q_ref")):
        P, _ = hand.shape_points(res.solutions[key][1], jacobians=False)
        P = (P @ X[:3, :3].T + X[:3, 3]) * 1e3
        k = len(hand.shapes)
        np.testing.assert_allclose(s.shapes[config].a, P[:k], atol=1e-9)
        np.testing.assert_allclose(s.shapes[config].b, P[k:], atol=1e-9)
        np.testing.assert_allclose(s.shapes[config].radius,
                                   [sh.radius * 1e3 for sh in hand.shapes])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    t = np.clip(((p - a) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


@pytest.mark.parametrize("length", [0.0, 0.3, 7.0])
def test_capsule_outline_is_at_its_radius_from_the_segment(length):
    from kinegrasp_cli.plot_scene import capsule_mesh, capsule_outline

    rng = np.random.default_rng(int(10 * length))
    a = np.array([*rng.uniform(-5, 5, 2), 0.0])
    u = np.array([*rng.standard_normal(2), 0.0])
    b = a + length * u / np.linalg.norm(u)
    r = 1.7
    o = capsule_outline(a, b, r, points=24)
    assert np.allclose(o[0], o[-1])  # closed
    np.testing.assert_allclose(_segment_distance(o, a, b), r, rtol=1e-12)
    # it goes once around: the outline encloses the segment (winding of its midpoint is 1)
    c = 0.5 * (a + b)
    ang = np.unwrap(np.arctan2(o[:, 1] - c[1], o[:, 0] - c[0]))
    assert abs(abs(ang[-1] - ang[0]) - 2 * np.pi) < 1e-9
    # and the 3D surface likewise, for a segment in any direction
    b3 = a + length * np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    grid = capsule_mesh(a, b3, r, around=12, along=5)
    np.testing.assert_allclose(_segment_distance(grid.reshape(3, -1).T, a, b3), r, rtol=1e-12)


def test_cli_show_draws_the_shapes(shapes_files, tmp_path):
    out, html = tmp_path / "f.png", tmp_path / "f.html"
    r = CliRunner().invoke(app, ["show", str(shapes_files["spatial"]), "-o", str(out),
                                 "--html", str(html)])
    assert r.exit_code == 0, r.output
    assert_png(out)
    assert_html(html)
    assert "collision shapes, touching q^t" in html.read_text(encoding="utf-8")
