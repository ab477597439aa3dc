"""Pictures of answers: the three cameras as frusta with the input's points and lines
triangulated from them, one 3D panel per real solution of a solve, or the estimated
cameras with inliers and outliers. PNG bytes out.

matplotlib is an optional extra (`pip install 'trifocal[plot]'`), imported only when a
picture is drawn: without it PlotUnavailable says how to get it. Only matplotlib's
object API is used (Figure + the Agg canvas, no pyplot): no global state, so the API
can draw in its thread pool.
"""

from __future__ import annotations

import io
import math

import numpy as np

DPI = 100
PANEL_PX = (420, 380)  # one solution's panel in the default size
SINGLE_PX = (900, 700)  # a picture of one configuration
MAX_PX = 4000  # each side: larger requests are refused (memory)
VIEW_COLOURS = ("tab:blue", "tab:orange", "tab:purple")
INLIER, OUTLIER = "tab:green", "tab:red"
FOV_HALF = 0.4  # frustum half-width in normalised coordinates (about 44 degrees)
FAR = 20.0  # features farther than FAR x the scene's size from its centre are left out


class PlotUnavailable(RuntimeError):
    """matplotlib is not installed."""


class PlotError(ValueError):
    """The result cannot be drawn (not a solve or estimation result, no such solution)."""


def require_matplotlib():
    """matplotlib's Figure and Agg canvas classes; PlotUnavailable without it."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as e:
        raise PlotUnavailable("pictures need matplotlib: pip install 'trifocal[plot]'") from e
    return Figure, FigureCanvasAgg


def available() -> bool:
    try:
        require_matplotlib()
    except PlotUnavailable:
        return False
    return True


# -- input features, calibrated

def _K(intrinsics, i):
    return np.eye(3) if intrinsics is None else np.asarray(intrinsics[i], dtype=float)


def _point(v, K):
    x = np.asarray(v, dtype=float)
    x = np.append(x, 1.0) if x.size == 2 else x
    return np.linalg.solve(K, x)


def _line(v, K):
    """A homogeneous line [a, b, c] or a segment [x1, y1, x2, y2] (pixels), calibrated."""
    v = np.asarray(v, dtype=float)
    if v.size == 4:
        v = np.cross([v[0], v[1], 1.0], [v[2], v[3], 1.0])
    return K.T @ v


def features(payload: dict | None) -> list[list[tuple[str, np.ndarray]]]:
    """The input's features, one list of (P or L, calibrated 3-vector) per view, for a
    solve payload (correspondences) or an estimation input (points, lines); [] for
    none. Point features first, then lines (the order of an estimation's inliers)."""
    if not payload:
        return []
    intr = payload.get("intrinsics")
    out = []
    if "correspondences" in payload:
        for c in payload["correspondences"]:
            out.append([(k, _point(v, _K(intr, i)) if k == "P" else _line(v, _K(intr, i)))
                        for i, (k, v) in enumerate(zip(c["type"], c["views"]))])
        return out
    for tr in payload.get("points") or []:
        out.append([("P", _point(v, _K(intr, i))) for i, v in enumerate(tr)])
    for tr in payload.get("lines") or []:
        out.append([("L", _line(v, _K(intr, i))) for i, v in enumerate(tr)])
    return out


def _rows(feature, cameras):
    """Linear rows in X (homogeneous 3D point) of each view's observation."""
    rows = []
    for (kind, v), P in zip(feature, cameras):
        if kind == "P":
            rows.extend(np.cross(v, P.T).T)  # v x (P X) = 0: three rows, rank two
        else:
            rows.append(v @ P)  # the back-projected plane
    return np.array(rows)


def triangulate(feats, cameras):
    """[(kind, geometry)]: ("point", X (3,)) for a feature with a point in some view
    (least squares over all its rows), ("line", (X0, d)) for three lines (the planes'
    best common line: a point and a unit direction), ("none", None) at infinity."""
    P = [np.asarray(c, dtype=float) for c in cameras]
    out = []
    for f in feats:
        M = _rows(f, P)
        M = M / np.maximum(np.linalg.norm(M, axis=1, keepdims=True), 1e-300)
        _, _, Vt = np.linalg.svd(M)
        if any(k == "P" for k, _ in f):
            X = Vt[-1]
            out.append(("point", X[:3] / X[3]) if abs(X[3]) > 1e-12 else ("none", None))
            continue
        N = Vt[-2:]  # two points spanning the line
        w = N[:, 3]
        if np.abs(w).max() < 1e-12:
            out.append(("none", None))
            continue
        a = N[int(np.argmax(np.abs(w)))]
        b = N[1 - int(np.argmax(np.abs(w)))]
        X0 = a[:3] / a[3]
        d = b[:3] - b[3] * X0  # b - (b_w / a_w) a, up to scale: its direction
        n = np.linalg.norm(d)
        out.append(("line", (X0, d / n)) if n > 1e-12 else ("none", None))
    return out


def centre(P):
    P = np.asarray(P, dtype=float)
    return -P[:, :3].T @ P[:, 3]


# -- drawing

def _w(points):
    """World (x, y, z) to the axes' (x, z, -y): depth along the optical axis of A
    goes into the picture and image-up (-y) is up."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    return p[:, 0], p[:, 2], -p[:, 1]


def _frustum(ax, P, scale, colour, label):
    R, c = np.asarray(P, dtype=float)[:, :3], centre(P)
    h = FOV_HALF
    corners = [c + scale * (R.T @ np.array([x, y, 1.0]))
               for x, y in ((-h, -h), (h, -h), (h, h), (-h, h))]
    for q in corners:
        ax.plot(*_w([c, q]), color=colour, lw=1)
    ax.plot(*_w(corners + corners[:1]), color=colour, lw=1.5)
    x, y, z = (float(a[0]) for a in _w(c))
    ax.text(x, y, z, f" {label}", color=colour, fontsize=9, weight="bold")


def _scene_scale(cameras):
    cs = np.array([centre(P) for P in cameras])
    d = [np.linalg.norm(cs[i] - cs[j]) for i in range(3) for j in range(i + 1, 3)]
    s = float(np.median(d))
    return s if s > 1e-9 else 1.0, cs.mean(axis=0)


def _draw_configuration(ax, cameras, geoms, colours, title):
    scale, mid = _scene_scale(cameras)
    pts = [mid] + [centre(P) for P in cameras]
    near = [g for k, g in geoms if k == "point" and np.linalg.norm(g - mid) < FAR * scale]
    focus = np.median(near, axis=0) if near else mid  # where the lines are cut
    for (kind, g), col in zip(geoms, colours):
        marker = "o" if col != OUTLIER else "x"
        if kind == "point" and np.linalg.norm(g - mid) < FAR * scale:
            ax.scatter(*_w(g), color=col, s=14, marker=marker, depthshade=False)
            pts.append(g)
        elif kind == "line":
            X0, d = g
            foot = X0 + d * float(d @ (focus - X0))  # nearest to the points' middle
            if np.linalg.norm(foot - mid) < FAR * scale:
                seg = [foot - 0.6 * scale * d, foot + 0.6 * scale * d]
                ax.plot(*_w(seg), color=col, lw=1.5, ls="-" if col != OUTLIER else ":")
                pts.extend(seg)
    pts = np.column_stack(_w(pts))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 0.5 * scale)
    for P, col, lab in zip(cameras, VIEW_COLOURS, "ABC"):  # sized to be seen
        _frustum(ax, P, max(0.3 * scale, 0.2 * r), col, lab)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "z"), (ax.zaxis, "-y")):
        axis.set_ticklabels([])
        axis.set_label_text(name, fontsize=7)
        axis.labelpad = -12
    ax.view_init(elev=18, azim=-62)
    ax.set_title(title, fontsize=9)


def _png(fig, canvas_cls) -> bytes:
    buf = io.BytesIO()
    canvas_cls(fig).print_png(buf)
    return buf.getvalue()


def default_size(result: dict, solution: int | None = None) -> tuple[int, int]:
    """(width, height) in pixels of render(result)'s picture when no size is given."""
    if solution is not None or kind_of(result) == "estimation":
        return SINGLE_PX
    return _default_size(sum(1 for s in result["solutions"] if s.get("real")))


def _default_size(n_panels):
    if n_panels <= 1:
        return SINGLE_PX
    cols, rows = _grid(n_panels)
    return cols * PANEL_PX[0], rows * PANEL_PX[1] + 40


def _size(size, n_panels):
    if size is None:
        return _default_size(n_panels)
    w, h = int(size[0]), int(size[1])
    if not (16 <= w <= MAX_PX and 16 <= h <= MAX_PX):
        raise PlotError(f"size {w}x{h}: each side between 16 and {MAX_PX} pixels")
    return w, h


def _grid(n):
    cols = math.ceil(math.sqrt(n))
    return cols, math.ceil(n / cols)


def kind_of(result: dict) -> str:
    """"estimation" (cameras and inliers) or "solve" (solutions); PlotError else."""
    if isinstance(result, dict) and "cameras" in result and "inliers" in result:
        return "estimation"
    if isinstance(result, dict) and "solutions" in result:
        return "solve"
    raise PlotError("not a solve result (solutions) nor an estimation result "
                    "(cameras, inliers)")


def render(result: dict, payload: dict | None = None, *, solution: int | None = None,
           size: tuple[int, int] | None = None) -> bytes:
    """PNG of a result (kind_of decides which picture), with the input `payload` (a
    solve payload or an estimation input) for the points and lines; without it only
    the cameras are drawn. solution: the K-th real solution only (1-based, as in the
    CLI's summary). size: (width, height) in pixels, else from the panel count."""
    if kind_of(result) == "estimation":
        return render_estimation(result, payload, size=size)
    return render_solve(result, payload, solution=solution, size=size)


def render_solve(result, payload=None, *, solution=None, size=None) -> bytes:
    """One panel per real solution (or only the `solution`-th, 1-based)."""
    Figure, Canvas = require_matplotlib()
    real = [(k, s) for k, s in enumerate(r for r in result["solutions"] if r.get("real"))]
    if solution is not None:
        if not 1 <= solution <= len(real):
            raise PlotError(f"solution {solution}: the result has {len(real)} real "
                            "solution(s), numbered from 1")
        real = [real[solution - 1]]
    feats = features(payload)
    n = max(len(real), 1)
    w, h = _size(size, n)
    fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI)
    head = (f"{result.get('problem', '')}: {result.get('n_real')} real of "
            f"{result.get('n_solutions')} solutions ({result.get('status')})")
    fig.suptitle(head, fontsize=11)
    if not real:
        fig.text(0.5, 0.5, "no real solutions", ha="center", va="center", fontsize=14)
        return _png(fig, Canvas)
    cols, rows = _grid(n)
    for i, (k, s) in enumerate(real):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        cams = [np.asarray(P, dtype=float) for P in s["cameras"]]
        geoms = triangulate(feats, cams)
        cheiral = {True: "cheiral", False: "not cheiral"}.get(s.get("cheiral"), "")
        _draw_configuration(ax, cams, geoms, ["black"] * len(geoms),
                            f"#{k + 1}  residual {s.get('residual', 0):.0e}  {cheiral}")
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.02, top=0.93 if n > 1 else 0.9,
                        wspace=0.05, hspace=0.15)
    return _png(fig, Canvas)


def render_estimation(result, payload=None, *, size=None) -> bytes:
    """The estimated cameras, inlier features green, outliers red."""
    Figure, Canvas = require_matplotlib()
    cams = [np.asarray(P, dtype=float) for P in result["cameras"]]
    if len(cams) != 3 or any(P.shape != (3, 4) for P in cams):
        raise PlotError("an estimation's cameras are three 3x4 matrices")
    feats = features(payload)
    inl = result.get("inliers") or {}
    flags = list(inl.get("points") or []) + list(inl.get("lines") or [])
    if feats and len(flags) != len(feats):
        raise PlotError(f"inliers: {len(flags)} flags for {len(feats)} input features")
    geoms = triangulate(feats, cams)
    w, h = _size(size, 1)
    fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    n_in = sum(bool(f) for f in flags)
    _draw_configuration(ax, cams, geoms, [INLIER if f else OUTLIER for f in flags],
                        f"{n_in} inliers (green), {len(flags) - n_in} outliers (red)")
    fig.suptitle(f"estimation{': ' + result['problem'] if result.get('problem') else ''}",
                 fontsize=11)
    return _png(fig, Canvas)


# -- benchmark figure

def real_count_histograms(rows_by_problem: dict[str, list[int]], size=None) -> bytes:
    """One small histogram per problem of its instances' real-solution counts."""
    Figure, Canvas = require_matplotlib()
    from matplotlib.ticker import MaxNLocator

    names = list(rows_by_problem)
    n = max(len(names), 1)
    cols = min(6, n)
    rows = math.ceil(n / cols)
    w, h = size or (cols * 260, rows * 190 + 90)
    fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI)
    for i, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, i + 1)
        counts = np.asarray(rows_by_problem[name], dtype=int)
        if counts.size:
            edges = np.arange(counts.min(), counts.max() + 2) - 0.5
            if edges.size > 40:
                edges = np.linspace(counts.min() - 0.5, counts.max() + 0.5, 41)
            ax.hist(counts, bins=edges, color="tab:blue")
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=6)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle("instances (y) by number of real solutions (x), per problem",
                 fontsize=11, y=1 - 12 / h, va="top")
    fig.subplots_adjust(left=0.03, right=0.99, bottom=30 / h, top=1 - 70 / h,
                        wspace=0.3, hspace=0.6)
    return _png(fig, Canvas)
