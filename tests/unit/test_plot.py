"""Pictures: triangulation of the input against a known scene, PNGs that decode to the
asked size with the drawing on them (Example 5's 18 real configurations, one solution,
an estimation's inliers and outliers), and the clear refusal without matplotlib."""

import io
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solver_core import cli, plot

ROOT = Path(__file__).resolve().parents[2]
EX5 = ROOT / "examples" / "example5.json"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


def decode(png: bytes) -> np.ndarray:
    """(height, width, channels) uint8 pixels of a PNG (Pillow ships with matplotlib)."""
    from PIL import Image

    assert png[:8] == PNG_MAGIC
    img = Image.open(io.BytesIO(png))
    img.load()  # a truncated or corrupt file fails here
    return np.asarray(img.convert("RGB"))


def colour_pixels(img, rgb, tol=40):
    return int((np.abs(img.astype(int) - rgb).max(axis=2) < tol).sum())


def scene(rng, n_points=6, n_lines=3):
    """Cameras (A = [I | 0]) and 3D points and lines in front of all three."""
    cams = [np.eye(3, 4)]
    for rv, t in (([0.0, 0.2, 0.05], [-1.0, 0.1, 0.2]), ([0.05, -0.25, 0.0], [1.0, 0.0, 0.3])):
        cams.append(np.hstack([Rotation.from_rotvec(rv).as_matrix(), np.array(t)[:, None]]))
    X = np.column_stack([rng.uniform(-1, 1, (n_points, 2)), rng.uniform(4, 6, n_points)])
    L = [(np.r_[rng.uniform(-1, 1, 2), rng.uniform(4, 6)],
          np.r_[rng.uniform(-1, 1, 2), rng.uniform(4, 6)]) for _ in range(n_lines)]
    return cams, X, L


def pix(P, X):
    x = K @ P @ np.append(X, 1.0)
    return x[:2] / x[2]


def estimation_input(cams, X, L):
    return {"points": [[pix(P, x).tolist() for P in cams] for x in X],
            "lines": [[[*pix(P, a), *pix(P, b)] for P in cams] for a, b in L],
            "intrinsics": [K.tolist()] * 3}


def test_triangulation_recovers_the_scene(rng):
    cams, X, L = scene(rng)
    geoms = plot.triangulate(plot.features(estimation_input(cams, X, L)), cams)
    assert [k for k, _ in geoms] == ["point"] * len(X) + ["line"] * len(L)
    for (_, g), x in zip(geoms, X):
        assert np.allclose(g, x, atol=1e-8)
    for (_, (X0, d)), (a, b) in zip(geoms[len(X):], L):
        u = (b - a) / np.linalg.norm(b - a)
        assert abs(abs(d @ u) - 1) < 1e-8  # parallel
        assert np.linalg.norm(np.cross(X0 - a, u)) < 1e-7  # X0 on the line
    # a solve payload's mixed kinds: PPL (point, point, line through the point), PLL
    x = X[0]
    line_through = [np.cross(P @ np.append(x, 1), P @ np.append(X[1], 1)) for P in cams]
    payload = {"correspondences": [
        {"type": "PPL", "views": [(cams[0] @ np.append(x, 1)).tolist(),
                                  (cams[1] @ np.append(x, 1)).tolist(),
                                  line_through[2].tolist()]},
        {"type": "PLL", "views": [(cams[0] @ np.append(x, 1)).tolist(),
                                  line_through[1].tolist(), line_through[2].tolist()]}]}
    for kind, g in plot.triangulate(plot.features(payload), cams):
        assert kind == "point" and np.allclose(g, x, atol=1e-8)


@pytest.fixture(scope="module")
def ex5():
    from solver_core.solve import solve

    payload = json.loads(EX5.read_text())
    return solve(payload, method="optimal").to_json(), payload


def test_example5_renders_its_18_real_configurations(ex5):
    result, payload = ex5
    assert (result["n_solutions"], result["n_real"]) == (160, 18)
    png = plot.render(result, payload)
    img = decode(png)
    cols, rows = plot._grid(18)
    assert (cols, rows) == (5, 4)
    assert img.shape == (rows * plot.PANEL_PX[1] + 40, cols * plot.PANEL_PX[0], 3)
    # drawn, not blank: each camera's colour and the black points are on it
    for rgb in ((31, 119, 180), (255, 127, 14), (148, 103, 189), (0, 0, 0)):
        assert colour_pixels(img, rgb) > 200, rgb
    # the asked size exactly, and one solution alone
    assert decode(plot.render(result, payload, size=(640, 480))).shape == (480, 640, 3)
    one = decode(plot.render(result, payload, solution=18))
    assert one.shape == (plot.SINGLE_PX[1], plot.SINGLE_PX[0], 3)
    with pytest.raises(plot.PlotError, match="18 real"):
        plot.render(result, payload, solution=19)


def test_estimation_shows_inliers_and_outliers(rng):
    cams, X, L = scene(rng, n_points=12, n_lines=4)
    data = estimation_input(cams, X, L)
    flags = {"points": [i % 3 != 0 for i in range(12)], "lines": [True, True, False, True]}
    result = {"cameras": [P.tolist() for P in cams], "inliers": flags}
    img = decode(plot.render(result, data, size=(800, 600)))
    assert img.shape == (600, 800, 3)
    green, red = colour_pixels(img, (44, 160, 44)), colour_pixels(img, (214, 39, 40))
    assert green > 100 and red > 20
    with pytest.raises(plot.PlotError, match="flags"):
        plot.render({**result, "inliers": {"points": [True]}}, data)


def test_no_real_solution_and_not_a_result():
    empty = {"problem": "1PPP+4PPL", "n_solutions": 2, "n_real": 0, "status": "complete",
             "solutions": [{"real": False, "cameras": [np.eye(3, 4).tolist()] * 3}] * 2}
    assert decode(plot.render(empty, size=(300, 200))).shape == (200, 300, 3)
    with pytest.raises(plot.PlotError, match="not a solve result"):
        plot.render({"n_real": 3})


def test_cli_plot_writes_the_png(tmp_path, ex5, capsys):
    result, _ = ex5
    rf = tmp_path / "ex5.json"
    rf.write_text(json.dumps(result))
    out = tmp_path / "cams.png"
    assert cli.main(["plot", str(rf), "--input", str(EX5), "-o", str(out),
                     "--size", "1000x800"]) == 0
    assert decode(out.read_bytes()).shape == (800, 1000, 3)
    job = tmp_path / "job.json"  # what GET /v1/jobs/{id} returns
    job.write_text(json.dumps({"id": "x", "status": "finished", "result": result}))
    assert cli.main(["plot", str(job), "-o", str(out), "--solution", "2"]) == 0
    assert decode(out.read_bytes()).shape == (plot.SINGLE_PX[1], plot.SINGLE_PX[0], 3)
    assert cli.main(["plot", str(rf), "-o", str(out), "--solution", "40"]) == cli.EXIT_INPUT
    assert "18 real" in capsys.readouterr().err


def test_without_matplotlib_a_clear_error(monkeypatch, tmp_path, capsys):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib fails
    assert not plot.available()
    with pytest.raises(plot.PlotUnavailable, match=r"pip install 'trifocal\[plot\]'"):
        plot.render({"solutions": []})
    f = tmp_path / "r.json"
    f.write_text(json.dumps({"solutions": []}))
    assert cli.main(["plot", str(f), "-o", str(tmp_path / "x.png")]) == cli.EXIT_UNAVAILABLE
    assert "trifocal[plot]" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_real_count_histograms_of_the_solve_benchmark():
    rows = [json.loads(line) for line in
            (ROOT / "results" / "solve.jsonl").read_text().splitlines()]
    counts = {r["problem"]: [x["n_real"] for x in r["rows"]] for r in rows}
    img = decode(plot.real_count_histograms(counts))
    n_rows = -(-len(counts) // 6)
    assert img.shape == (n_rows * 190 + 90, 6 * 260, 3)
    assert colour_pixels(img, (31, 119, 180)) > 1000  # the bars
    assert decode(plot.real_count_histograms({"a": [2, 4, 4]}, size=(300, 200))).shape == \
        (200, 300, 3)
