"""Robust estimation: validation, scoring kernels, refinement, and RANSAC on scenes with
outliers (solver_core.estimation)."""

import json

import numpy as np
import pytest

import solver_core
from solver_core.estimation import estimate_request, tracks_of
from solver_core.estimation_input import parse_estimation, parse_estimation_json
from solver_core.payload import InputError
from solver_core.refine import optimal_structure, refine, residuals_of, rodrigues
from solver_core.scenes import pose_errors_deg, robust_instance
from solver_core.scoring import errors
from solver_core.summary import estimation_summary


def _locs(excinfo):
    return {e["loc"]: e["msg"] for e in excinfo.value.errors}


# ----------------------------------------------------------------------------------
# validation


@pytest.fixture(scope="module")
def small_request():
    return robust_instance("object", 5, 0, 12, 4, 0.5, 0.0).request


def test_valid_request_parses(small_request):
    inp = parse_estimation(small_request)
    assert inp.points.shape == (12, 3, 2) and inp.segments.shape == (4, 3, 2, 2)
    assert np.allclose(np.hypot(inp.lines[..., 0], inp.lines[..., 1]), 1.0)
    # every segment endpoint lies on its homogeneous line
    e = np.concatenate([inp.segments, np.ones(inp.segments.shape[:3] + (1,))], axis=-1)
    assert np.abs(np.einsum("mvi,mvki->mvk", inp.lines, e)).max() < 1e-6
    assert inp.options["threshold_px"] == 2.0 and inp.options["seed"] == 0


@pytest.mark.parametrize("mutate, loc, words", [
    (lambda r: r["points"][3].__setitem__(1, [1.0]), "points[3][1]", "pixel point"),
    (lambda r: r["points"][2][0].__setitem__(0, float("nan")), "points[2][0]", "non-finite"),
    (lambda r: r["points"][0].pop(), "points[0]", "3 views"),
    (lambda r: r["lines"][1].__setitem__(2, [5.0, 5.0, 5.0, 5.0]), "lines[1][2]",
     "endpoints coincide"),
    (lambda r: r["lines"][0].__setitem__(0, [0.0, 0.0, 3.0]), "lines[0][0]", "infinity"),
    (lambda r: r["options"].update(threshold_px=-1), "options.threshold_px", "out of range"),
    (lambda r: r["options"].update(solver="fast"), "options.solver", "unknown solver"),
    (lambda r: r["options"].update(bogus=1), "options.bogus", "unknown option"),
    (lambda r: r["options"].update(min_iterations=10, max_iterations=5),
     "options.min_iterations", "exceed"),
    (lambda r: r["options"].update(problems=["5LLL+1PLL"]), "options.problems[0]",
     "needs 0 point and 6 line"),
    (lambda r: r["options"].update(time_limit_s=1e9), "options.time_limit_s", "out of range"),
    (lambda r: r.__setitem__("intrinsics", [[[1, 0, 0], [0, 1, 0], [0, 0, 0]]] * 3),
     "intrinsics[0]", "last row"),
    (lambda r: r.__setitem__("extra", 1), "extra", "unknown key"),
])
def test_bad_input_names_the_field(small_request, mutate, loc, words):
    req = json.loads(json.dumps(small_request))
    mutate(req)
    with pytest.raises(InputError) as ei:
        parse_estimation(req)
    locs = _locs(ei)
    assert loc in locs, locs
    assert words in locs[loc]


def test_too_few_features():
    req = robust_instance("object", 5, 0, 3, 0, 0.0, 0.0).request
    with pytest.raises(InputError) as ei:
        parse_estimation(req)
    assert "too few features" in _locs(ei)["points"]


def test_invalid_json_text():
    with pytest.raises(InputError) as ei:
        parse_estimation_json(b"{not json")
    assert "invalid JSON" in _locs(ei)["body"]


def test_homogeneous_lines_get_synthetic_endpoints(small_request):
    req = json.loads(json.dumps(small_request))
    inp0 = parse_estimation(req)
    req["lines"] = inp0.lines.tolist()  # the same lines, as [a, b, c]
    inp = parse_estimation(req)
    assert not inp.line_is_segment.any()
    e = np.concatenate([inp.segments, np.ones(inp.segments.shape[:3] + (1,))], axis=-1)
    assert np.abs(np.einsum("mvi,mvki->mvk", inp.lines, e)).max() < 1e-6
    f = inp.K[0, 0, 0]
    lengths = np.linalg.norm(inp.segments[..., 1, :] - inp.segments[..., 0, :], axis=-1)
    assert np.allclose(lengths, 0.1 * f)


# ----------------------------------------------------------------------------------
# scoring and refinement


@pytest.fixture(scope="module")
def exact():
    inst = robust_instance("sideways", 5, 1, 30, 10, 0.0, 0.0)
    return inst, tracks_of(parse_estimation(inst.request))


def test_true_cameras_score_zero_and_mirror_is_rejected(exact):
    inst, d = exact
    cams = np.array(inst.scene.cams)
    E = errors(cams[None], d.K, d.x, d.px, d.l, d.seg)[0]
    assert E.max() < 1e-12
    mirror = cams.copy()
    mirror[:, :, 3] *= -1  # the same images, every depth negated
    Em = errors(mirror[None], d.K, d.x, d.px, d.l, d.seg)[0]
    assert np.isinf(Em).all()
    wrong = cams.copy()
    wrong[2, :, :3] = wrong[2, :, :3] @ rodrigues(np.array([0.0, 0.02, 0.0]))
    Ew = errors(wrong[None], d.K, d.x, d.px, d.l, d.seg)[0]
    assert np.median(Ew) > 4.0  # 1.1° off in C: pixels off on most tracks


def test_optimal_structure_reprojects_exactly(exact):
    inst, d = exact
    cams = np.array(inst.scene.cams)
    X, P0, D = optimal_structure(cams, d)
    assert np.abs(residuals_of(cams, d, X, P0, D)).max() < 1e-6


def test_refinement_reaches_the_noise_floor_and_never_raises_the_cost():
    inst = robust_instance("object", 5, 2, 150, 30, 1.0, 0.0)
    d = tracks_of(parse_estimation(inst.request))
    truth = np.array(inst.scene.cams)
    floor = refine(truth, d)  # the optimum near the truth: the noise floor
    rng = np.random.default_rng(3)
    start = truth.copy()
    for v in (1, 2):
        start[v, :, :3] = start[v, :, :3] @ rodrigues(rng.normal(0, 0.02, 3))
    start[2, :, 3] += rng.normal(0, 0.02, 3)
    r = refine(start, d)
    assert r.final_cost <= r.initial_cost
    assert r.final_cost <= floor.final_cost * (1 + 1e-6)
    err = pose_errors_deg(r.cams, inst.scene)["max"]
    err_floor = pose_errors_deg(floor.cams, inst.scene)["max"]
    assert pose_errors_deg(start, inst.scene)["max"] > 5 * err_floor
    assert err <= 1.05 * err_floor + 1e-3
    assert np.linalg.norm(r.cams[1, :, 3]) == pytest.approx(1.0)


# ----------------------------------------------------------------------------------
# RANSAC


@pytest.mark.parametrize("family, n_points, n_lines", [
    ("object", 120, 0), ("forward", 120, 30),
])
def test_estimate_recovers_the_cameras_with_outliers(family, n_points, n_lines):
    inst = robust_instance(family, 7, 0, n_points, n_lines, 1.0, 0.3)
    res = estimate_request(inst.request)
    assert res.status == "ok"
    # the noise floor: the refinement from the true cameras over the true inliers
    d = tracks_of(parse_estimation(inst.request))
    floor = refine(np.array(inst.scene.cams), d.subset(~inst.outlier_points,
                                                              ~inst.outlier_lines))
    err_floor = pose_errors_deg(floor.cams, inst.scene)["max"]
    err = pose_errors_deg(res.cameras, inst.scene)
    assert err["max"] < 1.5 * err_floor + 0.2, (err, err_floor)
    true_p = ~inst.outlier_points
    assert (res.inliers_points & inst.outlier_points).sum() <= 1
    assert (res.inliers_points & true_p).sum() >= 0.7 * true_p.sum()
    if n_lines:
        true_l = ~inst.outlier_lines
        assert (res.inliers_lines & inst.outlier_lines).sum() <= 1
        assert (res.inliers_lines & true_l).sum() >= 0.6 * true_l.sum()
    assert res.refinement["final_cost"] <= res.refinement["initial_cost"]
    assert len(res.rms_px) == 3 and max(res.rms_px) < 2.0
    out = res.to_dict()
    assert len(out["inliers"]["points"]) == n_points
    assert out["cameras"][0] == [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0]]
    assert out["stats"]["seed"] == 0


def test_same_seed_same_answer_and_the_package_entry_point():
    inst = robust_instance("sideways", 7, 1, 80, 0, 1.0, 0.25, options={"seed": 11})
    req = inst.request
    a = estimate_request(req)
    b = solver_core.estimate(np.array(req["points"]), None, req["intrinsics"], req["options"])
    assert a.status == b.status == "ok"
    assert np.array_equal(a.cameras, b.cameras)
    assert np.array_equal(a.inliers_points, b.inliers_points)
    assert a.iterations == b.iterations and a.stats["seed"] == 11


def test_random_pixels_give_no_model():
    """A minimal sample fits itself: on random pixels that is all a model has, and it
    must not be reported as the cameras."""
    req = robust_instance("object", 7, 2, 60, 0, 1.0, 0.0).request
    rng = np.random.default_rng(0)
    req["points"] = rng.uniform(0, 640, (60, 3, 2)).tolist()
    req["options"] = {"max_iterations": 1000}
    res = estimate_request(req)
    assert res.status == "no_model" and res.cameras is None
    assert not res.inliers_points.any()
    assert "not a model the data confirm" in res.warnings[0] or "no minimal" in res.warnings[0]


def test_optimal_solver_samples():
    """solver "optimal": every real solution of each sample (complete solver) is scored;
    two samples of a clean scene are enough for the cameras."""
    inst = robust_instance("object", 9, 0, 60, 0, 0.5, 0.0,
                           options={"solver": "optimal", "min_iterations": 2,
                                    "max_iterations": 2})
    res = estimate_request(inst.request)
    assert res.status == "ok" and res.iterations == 2
    assert res.stats["optimal_samples"] == 2 and res.stats["anchor_samples"] == 0
    assert res.stats["optimal_models"] >= 2  # real, points in front
    assert pose_errors_deg(res.cameras, inst.scene)["max"] < 1.0


def test_a_boolean_coordinate_anywhere_is_named():
    """JSON true/false would pass as 1.0/0.0 through numpy: the 6th of 60 tracks
    (360 coordinates; a spot check of 200, from the end, missed it)."""
    req = robust_instance("object", 5, 3, 60, 0, 0.5, 0.0).request
    req["points"][5][2][1] = True
    with pytest.raises(InputError) as ei:
        parse_estimation(req)
    assert "a boolean" in _locs(ei)["points[5][2]"]


def test_the_refinements_cameras_are_its_documented_parametrisation(rng):
    """The outer problem's cameras (one numba call per evaluation) are R_B⁰ exp([ω_B]×),
    R_C⁰ exp([ω_C]×), t_B⁰ + a e₁ + b e₂ normalised and t_C⁰ + δ (refine's docstring),
    built with the numpy rodrigues, and K @ cams: small and large steps, and ω = 0."""
    from solver_core.refine import _Model, pixel_cams

    inst = robust_instance("object", 7, 0, 30, 0, noise_px=0.0)
    cams = np.stack(inst.scene.cams).astype(float)
    tracks = tracks_of(parse_estimation(inst.request))
    model = _Model(cams, tracks, None)
    for scale in (0.0, 1e-9, 1e-3, 0.5):
        p = rng.normal(0, scale, 11) if scale else np.zeros(11)
        tB = model.tB0 + p[6] * model.tB_basis[0] + p[7] * model.tB_basis[1]
        want = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]),
                         np.hstack([cams[1, :, :3] @ rodrigues(p[0:3]),
                                    (tB / np.linalg.norm(tB))[:, None]]),
                         np.hstack([cams[2, :, :3] @ rodrigues(p[3:6]),
                                    (cams[2, :, 3] + p[8:11])[:, None]])])
        got, KP = model.pixel_cams(p)
        assert np.abs(got - want).max() <= 1e-15 * max(1.0, np.abs(want).max())
        ref = pixel_cams(tracks.K, want)
        assert np.abs(KP - ref).max() <= 1e-12 * np.abs(ref).max()


# ----------------------------------------------------------------------------------
# line-heavy data: junction tracks (solver_core.junctions)


def test_junctions_are_the_meeting_points_of_lines_that_meet():
    """Noiseless forward scene (facades, road): a junction track is explained exactly by
    the true cameras exactly when its two 3D lines meet; there are such pairs."""
    from solver_core.junctions import junction_tracks
    from solver_core.scenes import sample_scene, scene_rng

    sc = sample_scene("forward", scene_rng(3, "forward", 0))
    rng = np.random.default_rng(1)
    S = sc.sample_segments(40, rng)
    px, pairs = junction_tracks(sc.project_segments(S))
    assert len(px) == len(pairs) > 0
    d = tracks_of(parse_estimation({"points": px.tolist(), "lines": [],
                                    "intrinsics": sc.K.tolist()}))
    E = errors(np.array(sc.cams)[None], d.K, d.x, d.px, d.l, d.seg)[0]
    a, b = S[pairs[:, 0]], S[pairs[:, 1]]
    u, v = a[:, 1] - a[:, 0], b[:, 1] - b[:, 0]
    n = np.cross(u, v)
    gap = np.abs(np.sum((b[:, 0] - a[:, 0]) * n, axis=1)) / np.linalg.norm(n, axis=1)
    size = np.linalg.norm(a[:, 0], axis=1)
    meet = gap < 1e-9 * size
    assert meet.sum() >= 5  # coplanar segments of one facade or the road
    assert np.all(E[meet] < 1e-12)
    assert np.all(E[~meet] > 1e-6)


def test_line_heavy_estimation_samples_junctions():
    """40 segments, 25 % wrong matches, 1 px, no points: 3PPP+1PPL samples from junction
    tracks recover the cameras within 2° (the line problems' anchor solvers succeed on
    < 2 % of samples and ran to the time limit here); with junctions off, samples are
    5LLL+1PLL's again."""
    for i in (0, 1):
        inst = robust_instance("forward", 2026, i, 0, 40, 1.0, 0.25,
                               options={"seed": i, "threshold_px": 2.0})
        res = estimate_request(inst.request)
        assert res.status == "ok" and res.stopped == "converged"
        assert res.samples == {"3PPP+1PPL": res.iterations}
        j = res.stats["junctions"]
        assert j["used"] and j["tracks"] > 20 and j["inliers"] >= 4
        assert pose_errors_deg(res.cameras, inst.scene)["max"] < 2.0
        assert (res.inliers_lines & inst.outlier_lines).sum() <= 1
        text = estimation_summary(json.loads(json.dumps(res.to_dict())))
        assert f"junctions (where two line tracks meet): {j['tracks']} tracks" in text
    inst = robust_instance("forward", 2026, 0, 0, 40, 1.0, 0.25,
                           options={"junctions": False, "solver": "anchor",
                                    "max_iterations": 64, "min_iterations": 64})
    res = estimate_request(inst.request)
    assert list(res.samples) == ["5LLL+1PLL"] and res.stats["junctions"]["used"] is False


def test_junction_samples_do_not_learn_an_optimistic_solver_success():
    """Where point samples draw from junction tracks, the stopping rule takes the
    minimal solver's success as JUNCTION_SOLVER_SUCCESS whatever the running count says
    (a wrong model fits many junctions and its all-inlier samples reproduce it); own
    points keep the running estimate."""
    from types import SimpleNamespace

    from solver_core.estimation import JUNCTION_SOLVER_SUCCESS, _iterations_needed

    best = SimpleNamespace(cams=np.eye(3), inliers=np.ones(10, bool))
    data = SimpleNamespace(x=np.zeros((0, 3, 3)), l=np.zeros((10, 3, 3)))
    pool_in = np.arange(40) % 2 == 0  # half the pool fits the best model
    success = {"3PPP+1PPL": [90, 100]}  # the running estimate: ~0.87
    own = _iterations_needed(best, pool_in, data, ["3PPP+1PPL"], success, 0.9999)
    junc = _iterations_needed(best, pool_in, data, ["3PPP+1PPL"], success, 0.9999,
                              junctions=True)
    assert junc == pytest.approx(np.log(1e-4) / np.log1p(-JUNCTION_SOLVER_SUCCESS / 16))
    assert own < 200 and junc > 7000


def test_line_heavy_search_runs_long_enough_to_find_the_cameras():
    """100 segments, 25 % wrong, 1 px, forward: with the running success estimate the
    rule stopped after 1536 samples on a model 74° off (scoring 179.5 against the true
    cameras' 143.4); with junction samples' fixed success it goes on and finds them."""
    inst = robust_instance("forward", 2026, 0, 0, 100, 1.0, 0.25,
                           options={"seed": 0, "threshold_px": 2.0})
    res = estimate_request(inst.request)
    assert res.status == "ok" and res.stats["junctions"]["used"]
    assert res.iterations > 5000
    assert pose_errors_deg(res.cameras, inst.scene)["max"] < 2.0


def test_problems_may_name_a_point_problem_that_junctions_make_applicable():
    """Segments alone: options.problems ["3PPP+1PPL"] is accepted (junction tracks give
    its point samples), recovers the cameras, and samples only 3PPP+1PPL; with junctions
    off, or with segments that meet nowhere, it is a 422 naming options.problems[0] and
    saying why."""
    inst = robust_instance("forward", 2026, 0, 0, 40, 1.0, 0.25,
                           options={"seed": 0, "threshold_px": 2.0,
                                    "problems": ["3PPP+1PPL"]})
    res = estimate_request(inst.request)
    assert res.status == "ok" and res.samples == {"3PPP+1PPL": res.iterations}
    assert res.stats["junctions"]["used"] and res.stats["junctions"]["tracks"] > 20
    assert pose_errors_deg(res.cameras, inst.scene)["max"] < 2.0
    off = json.loads(json.dumps(inst.request))
    off["options"]["junctions"] = False
    with pytest.raises(InputError) as ei:
        parse_estimation(off)
    msg = _locs(ei)["options.problems[0]"]
    assert "needs 4 point" in msg and "options.junctions is false" in msg
    # six horizontal segments per view: no two cross at ≥ 20°, so no junction tracks
    flat = {"lines": [[[0.0, 10.0 * k, 100.0, 10.0 * k + 1.0]] * 3 for k in range(6)],
            "options": {"problems": ["3PPP+1PPL"]}}
    with pytest.raises(InputError) as ei:
        parse_estimation(flat)
    assert "give 0 junction tracks" in _locs(ei)["options.problems[0]"]


def test_too_few_lines_for_any_problem_but_enough_junctions():
    """Five segments and no points: too few for 5LLL+1PLL, but their junction tracks
    make 3PPP+1PPL (and, as points, 1PPP+4LLL) applicable once they number ≥ 4: the
    request is valid exactly then, and junctions are not off."""
    from solver_core.junctions import junction_tracks

    valid = 0
    for i in range(6):
        req = robust_instance("forward", 7, i, 0, 5, 0.5, 0.0).request
        n_j = len(junction_tracks(np.asarray(req["lines"], float).reshape(5, 3, 2, 2))[0])
        if n_j >= 4:
            assert parse_estimation(req).n_lines == 5
            valid += 1
            req["options"] = {"junctions": False}
        with pytest.raises(InputError) as ei:
            parse_estimation(req)
        assert "too few features" in _locs(ei)["lines"]
    assert 0 < valid < 6  # both sides of the rule were exercised


@pytest.mark.parametrize("bad", ["yes", 1, [True]])
def test_junctions_option_is_validated(small_request, bad):
    req = json.loads(json.dumps(small_request))
    req["options"] = {"junctions": bad}
    with pytest.raises(InputError) as e:
        parse_estimation(req)
    assert "options.junctions" in _locs(e)


def test_the_documented_request_schema_names_every_option():
    """POST /v1/estimations' documented schema (additionalProperties false) lists exactly
    the options the validator knows, with the same defaults."""
    from service.routes.estimations import REQUEST_SCHEMA
    from solver_core.estimation_input import DEFAULT_OPTIONS

    props = REQUEST_SCHEMA["properties"]["options"]["properties"]
    assert set(props) == set(DEFAULT_OPTIONS)
    for k, v in props.items():
        if "default" in v:
            assert v["default"] == DEFAULT_OPTIONS[k], k


# ----------------------------------------------------------------------------------
# the local optimisation (solver_core.bundle)


def _perturbed(cams, rng, rot=0.01, shift=0.02):
    from solver_core.refine import normal_form

    c = np.array(cams, float)
    for v in (1, 2):
        c[v, :, :3] = c[v, :, :3] @ rodrigues(rng.normal(0, rot, 3))
        c[v, :, 3] += rng.normal(0, shift, 3)
    return normal_form(c)


@pytest.mark.parametrize("family, n_lines", [
    ("object", 0), ("forward", 0), ("sideways", 0), ("object", 40), ("sideways", 40),
])
def test_bundle_reaches_refines_minimum(family, n_lines):
    """150 points (and 40 lines) from cameras ~1° off: noiseless, the true cameras to
    1e-5°; with 1 px noise, a cost as refine measures it (each feature's structure by
    least squares, where the bundle's minimise the robust loss) within 0.1 % of refine's
    with 400 evaluations or lower (measured: 0.013 % above; with lines up to 80 % below,
    where refine's budget ran out), points alone within 0.1° of refine's pose (0.06°
    measured); never a cost above the start's."""
    from solver_core.bundle import refine_bundle
    from solver_core.refine import robust_cost

    rng = np.random.default_rng(4)
    for noise in (0.0, 1.0):
        inst = robust_instance(family, 2026, 3, 150, n_lines, noise, 0.0)
        d = tracks_of(parse_estimation(inst.request))
        start = _perturbed(inst.scene.cams, rng)
        out_c, c0, c1, steps, used = refine_bundle(start, d, 2.0, 200)
        assert c1 <= c0 < np.inf and steps > 0 and used >= 140 + n_lines
        err = pose_errors_deg(out_c, inst.scene)["max"]
        if noise == 0.0:
            assert err < 1e-5 and c1 < 1e-12
            continue
        ref = refine(start, d, loss="cauchy", scale=2.0, max_nfev=400)
        ours = robust_cost(residuals_of(out_c, d, *optimal_structure(out_c, d)), "cauchy",
                           2.0)
        assert ours <= ref.final_cost * (1 + 1e-3), (ours, ref.final_cost)
        if not n_lines:
            assert abs(err - pose_errors_deg(ref.cams, inst.scene)["max"]) < 0.1


def test_point_bundle_keeps_a_start_with_a_point_behind_a_camera():
    from solver_core.bundle import bundle_adjust

    inst = robust_instance("object", 2026, 3, 30, 0, 0.0, 0.0)
    d = tracks_of(parse_estimation(inst.request))
    cams = np.array(inst.scene.cams)
    X = optimal_structure(cams, d)[0]
    X[0] *= -1.0  # behind A
    none = np.zeros((0, 3))
    out_c, out_X = np.empty((3, 3, 4)), np.empty_like(X)
    c0, c1, steps = bundle_adjust(cams, d.K, d.px, X, d.seg, none, none, 2.0, 20, out_c,
                                  out_X, none.copy(), none.copy())
    assert c0 == c1 == np.inf and steps == 0
    assert np.array_equal(out_c, cams) and np.array_equal(out_X, X)


def test_the_workers_estimator_warm_up_finds_models():
    """Workers compile the estimator's kernels with two small estimations (points with
    lines, lines alone): both must find a model, or the warm-up compiled a path that
    real jobs do not take."""
    from worker.main import warm_estimator

    assert warm_estimator() == {"mixed": "ok", "lines": "ok"}
