"""Results for people: a short text summary of a solve result (the pinned JSON of
result.SolveResult.to_json, as the CLI, the API and the client return it).

The real solutions are shown as the motion of cameras B and C relative to A: rotation
angle and axis, translation direction (a configuration is defined up to one scale,
so |t_B| = 1 and |t_C| is relative to it), residual and cheirality.
"""

from __future__ import annotations

import numpy as np

MAX_ROWS = 50  # real solutions listed; the rest are counted (--json has them all)


def relative_motion(cameras) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(R, t) of B relative to A, (R, t) of C relative to A] for three real 3x4
    cameras [R | t] (user view order): P_X P_A^-1 restricted to the motion."""
    P = [np.asarray(c, dtype=float) for c in cameras]
    RA, tA = P[0][:, :3], P[0][:, 3]
    out = []
    for X in P[1:]:
        R = X[:, :3] @ RA.T
        out.append((R, X[:, 3] - R @ tA))
    return out


def angle_axis(R: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle in degrees (0..180) and unit axis of a rotation matrix (the
    nearest rotation of R, so a slightly non-orthogonal matrix is fine)."""
    from scipy.spatial.transform import Rotation

    v = Rotation.from_matrix(R).as_rotvec()
    angle = float(np.linalg.norm(v))
    axis = v / angle if angle > 1e-12 else np.array([0.0, 0.0, 1.0])
    return float(np.degrees(angle)), axis


def _vec(v) -> str:
    return "[" + " ".join(f"{x:+.3f}" for x in v) + "]"


def _cheiral(c) -> str:
    return {True: "yes", False: "no"}.get(c, "-")


def solution_rows(result: dict) -> list[dict]:
    """One row per real solution: index (1-based, in the result's order), and for B
    and C the angle (degrees), axis, translation direction and length relative to
    |t_B|; residual and cheiral."""
    rows = []
    for k, s in enumerate(result.get("solutions", [])):
        if not s.get("real"):
            continue
        (RB, tB), (RC, tC) = relative_motion(s["cameras"])
        scale = float(np.linalg.norm(tB)) or 1.0
        views = []
        for R, t in ((RB, tB), (RC, tC)):
            ang, axis = angle_axis(R)
            n = float(np.linalg.norm(t))
            views.append({"angle": ang, "axis": axis,
                          "t_dir": t / n if n > 0 else t, "t_len": n / scale})
        rows.append({"index": k + 1, "B": views[0], "C": views[1],
                     "residual": s.get("residual"), "cheiral": s.get("cheiral")})
    return rows


def solve_summary(result: dict, max_rows: int = MAX_ROWS) -> str:
    """A few lines for a person: problem, status, counts, timings, and a table of the
    real solutions (at most max_rows of them)."""
    lines = []
    prob = result.get("problem", "?")
    if result.get("input_problem") and result["input_problem"] != prob:
        prob += f" (input {result['input_problem']}, views {result.get('view_order')})"
    lines.append(f"problem    {prob}, degree {result.get('degree')}")
    lines.append(f"status     {result.get('status')}")
    n, nr = result.get("n_solutions", 0), result.get("n_real", 0)
    lines.append(f"solutions  {n} ({nr} real, {n - nr} complex)")
    st = result.get("stats") or {}
    if st:
        failed = st.get("failed_paths")
        if st.get("method") == "elimination":  # no path tracked: say what it did
            lines.append("method     elimination: closed form (five-point pose, then C "
                         "from three quadrics), no paths tracked"
                         + (f"; {failed} solutions short" if failed else ""))
        else:
            lines.append(f"method     {st.get('method')}: {st.get('paths')} paths"
                         + (f", {failed} failed" if failed is not None else ""))
        steps = st.get("steps") or []
        per = ", ".join(f"{s.get('strategy')} {s.get('seconds', 0):.2f} s" for s in steps)
        secs = st.get("seconds")
        lines.append("time       " + (f"{secs:.2f} s" if isinstance(secs, (int, float))
                                      else "-") + (f" ({per})" if len(steps) > 1 else ""))
    cert = st.get("certificates")
    if cert:  # options.certify: what the interval certificates proved (README)
        lines.append(f"certified  {cert['unique_zero']} of {n} unique zeros, pairwise distinct; "
                     f"{cert['real']} proven real, {cert['non_real']} proven non-real"
                     + (f", {cert['real_undecided']} undecided" if cert["real_undecided"] else "")
                     + (f"; {cert['excluded']} excluded" if cert["excluded"] else "")
                     + ("; complete and certified" if result.get("certified") else ""))
    for w in result.get("warnings") or []:
        lines.append(f"warning    {w}")
    rows = solution_rows(result)
    if not rows:
        lines.append("no real solutions")
        return "\n".join(lines)
    lines.append("")
    lines.append("real solutions: B and C relative to A; rotation angle (degrees) and axis,")
    lines.append("translation direction t and its length |t| (|t_B| = 1)")
    lines.append(f"{'#':>4}  view {'angle':>6}  {'axis':<22}  {'t':<22}  {'|t|':>6}  "
                 f"{'residual':>8}  cheiral")
    for r in rows[:max_rows]:
        for v in ("B", "C"):
            x = r[v]
            head = f"{r['index']:>4}" if v == "B" else " " * 4
            tail = f"  {r['residual']:8.1e}  {_cheiral(r['cheiral'])}" if v == "B" else ""
            lines.append(f"{head}  {v:<4} {x['angle']:6.1f}  {_vec(x['axis']):<22}  "
                         f"{_vec(x['t_dir']):<22}  {x['t_len']:6.3f}{tail}")
    if len(rows) > max_rows:
        lines.append(f"... and {len(rows) - max_rows} more real solutions (--json for all)")
    return "\n".join(lines)


def job_line(job: dict) -> str:
    """One line about a job of the API: id, status, attempts, queue and run times."""
    from datetime import datetime

    def t(k):
        v = job.get(k)
        return datetime.fromisoformat(v.replace("Z", "+00:00")) if v else None

    c, s, e = t("created_at"), t("started_at"), t("ended_at")
    parts = [f"job        {job.get('id')} {job.get('status')}"]
    if c and s:
        parts.append(f"queued {(s - c).total_seconds():.2f} s")
    if s and e:
        parts.append(f"ran {(e - s).total_seconds():.2f} s")
    if job.get("error"):
        parts.append(f"error: {job['error']}")
    return ", ".join(parts)


def estimation_summary(result: dict) -> str:
    """A few lines for a person about an estimation result (estimation.EstimationResult
    .to_dict): status, inliers, iterations, time, refinement, per-view RMS and the
    motion of B and C relative to A (|t_B| = 1)."""
    st = result.get("stats", {})
    n_in = result.get("n_inliers", {})
    n_p = len(result.get("inliers", {}).get("points", []))
    n_l = len(result.get("inliers", {}).get("lines", []))
    lines = [f"estimation: {result['status']} ({result.get('stopped')}), "
             f"{st.get('seconds', 0):.3f} s, seed {st.get('seed')}",
             f"inliers: {n_in.get('points', 0)} of {n_p} points, {n_in.get('lines', 0)} of "
             f"{n_l} lines (threshold {st.get('threshold_px')} px)",
             f"iterations: {result.get('iterations')} samples "
             + ", ".join(f"{k}: {v}" for k, v in result.get("samples", {}).items())
             + f"; needed {st.get('iterations_needed')}; minimal models: anchor "
             f"{st.get('anchor_models', 0)} of {st.get('anchor_samples', 0)} samples, optimal "
             f"{st.get('optimal_models', 0)} from {st.get('optimal_samples', 0)} "
             f"({st.get('fallbacks', 0)} fallbacks)"]
    junctions = st.get("junctions") or {}
    if junctions.get("used"):
        lines.append(f"junctions (where two line tracks meet): {junctions['tracks']} "
                     "tracks sampled with the points"
                     + (f", {junctions['inliers']} inliers" if "inliers" in junctions else ""))
    ref = result.get("refinement")
    if ref:
        lines.append(f"refinement: cost {ref['initial_cost']:.6g} -> {ref['final_cost']:.6g} "
                     f"over {ref.get('tracks')} tracks, {ref['iterations']} evaluations")
    if result.get("rms_px"):
        lines.append("rms px (A, B, C): " + ", ".join(f"{x:.3f}" for x in result["rms_px"]))
    if result.get("cameras"):
        (RB, tB), (RC, tC) = relative_motion(result["cameras"])
        scale = float(np.linalg.norm(tB)) or 1.0
        lines.append("view  angle°   axis                    t direction             |t|")
        for name, R, t in (("B", RB, tB), ("C", RC, tC)):
            ang, axis = angle_axis(R)
            n = float(np.linalg.norm(t))
            lines.append(f"{name:<5} {ang:7.3f}  {_vec(axis)}  {_vec(t / n if n else t)}  "
                         f"{n / scale:.3f}")
    for w in result.get("warnings", []):
        lines.append(f"warning: {w}")
    return "\n".join(lines)
