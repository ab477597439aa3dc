"""The command line for people: trifocal solve's summary and --json, exit codes, a
closed pipe, trifocal degrees' lines and --out; the summary's geometry."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solver_core import cli, summary

ROOT = Path(__file__).resolve().parents[2]
EX5 = str(ROOT / "examples" / "example5.json")


def rows_of(text):
    """The summary's table rows: (index, view, angle) of each view row."""
    out, index = [], None
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 9 and parts[1] == "B" and parts[0].isdigit():
            index = int(parts[0])
            out.append((index, "B", float(parts[2])))
        elif len(parts) >= 8 and parts[0] == "C" and index is not None:
            out.append((index, "C", float(parts[1])))
    return out


@pytest.fixture(scope="module")
def ex5_json():
    """Example 5 solved by the CLI with its own options (the witness method)."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert cli.main(["solve", EX5, "--json"]) == 0
    text = buf.getvalue()
    return text, json.loads(text)


def test_solve_prints_a_summary_of_example5(capsys, ex5_json):
    assert cli.main(["solve", EX5]) == 0
    out = capsys.readouterr().out
    assert "problem    1PPP+4PPL, degree 160" in out
    assert "status     complete" in out
    assert "solutions  160 (18 real, 142 complex)" in out
    assert "method     witness: 4912 paths, 0 failed" in out
    assert len(out.splitlines()) < 60  # a summary, not 19,745 lines
    rows = rows_of(out)
    assert [i for i, v, _ in rows if v == "B"] == list(range(1, 19))
    # the angles are those of B and C relative to A in the full result, in its order
    _, res = ex5_json
    real = [s for s in res["solutions"] if s["real"]]
    assert len(rows) == 36
    for (i, view, angle), (k, s, v) in zip(rows, [(k, s, v) for k, s in enumerate(real)
                                                 for v in (1, 2)]):
        assert (i, view) == (k + 1, "BC"[v - 1])
        R = np.array(s["cameras"][v])[:, :3] @ np.array(s["cameras"][0])[:, :3].T
        cos = (np.trace(R) - 1) / 2
        assert angle == pytest.approx(np.degrees(np.arccos(np.clip(cos, -1, 1))), abs=0.06)


def test_solve_json_is_the_full_result_compact_or_indented(capsys, ex5_json):
    text, res = ex5_json
    assert text.count("\n") == 1  # one line
    assert res["n_solutions"] == 160 and res["n_real"] == 18
    assert len(res["solutions"]) == 160 and res["stats"]["method"] == "witness"
    assert {"problem", "status", "stages", "stats", "versions"} <= set(res)
    assert cli.main(["solve", EX5, "--method", "optimal", "--indent", "2",
                     "--real-only"]) == 0
    out = capsys.readouterr().out
    assert out.startswith('{\n  "problem": "1PPP+4PPL"')
    ind = json.loads(out)
    assert ind["n_solutions"] == 160 and ind["n_real"] == 18 and len(ind["solutions"]) == 18


def test_closed_pipe_exits_quietly():
    """trifocal solve ... | head: no traceback, exit 141 (as cat or yes)."""
    p = subprocess.Popen([sys.executable, "-m", "solver_core.cli", "solve", EX5,
                          "--method", "optimal", "--indent", "1"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = p.stdout.readline()
    p.stdout.close()  # the reader goes away after one line
    err = p.stderr.read().decode()
    rc = p.wait(120)
    assert first == b"{\n"
    assert rc == cli.EXIT_PIPE, err
    assert "Traceback" not in err and "BrokenPipe" not in err


def test_invalid_input_and_missing_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"correspondences": [{"type": "PPP", "views": [[1, 2]] * 3}]}))
    assert cli.main(["solve", str(bad)]) == cli.EXIT_INPUT
    err = json.loads(capsys.readouterr().err)
    assert err["error"] == "invalid input" and err["errors"]
    assert cli.main(["solve", str(tmp_path / "none.json")]) == cli.EXIT_INPUT
    assert "none.json" in capsys.readouterr().err
    assert cli.main(["submit", str(tmp_path / "none.json")]) == cli.EXIT_INPUT
    with pytest.raises(SystemExit) as e:
        cli.main(["solve"])  # usage error: argparse's 2
    assert e.value.code == cli.EXIT_INPUT


def test_help_documents_the_exit_codes(capsys):
    for argv in (["--help"], ["solve", "--help"], ["wait", "--help"]):
        with pytest.raises(SystemExit):
            cli.main(argv)
        out = capsys.readouterr().out
        assert "exit status:" in out
        for code in (cli.EXIT_OK, cli.EXIT_INCOMPLETE, cli.EXIT_INPUT, cli.EXIT_PIPE):
            assert f"\n  {code} " in out


def test_degrees_prints_each_line_as_it_finishes_and_writes_only_with_out(
        tmp_path, monkeypatch, capsys):
    import solver_core.degrees as degrees

    seen_before = []

    def fake(problem, instances, seed, threads=None, certify=False):
        seen_before.append(capsys.readouterr().out)  # what was printed before this one
        return {"problem": problem.name, "degree": problem.degree, "match": True,
                "runs": [{"seed": 1, "found": problem.degree, "status": "complete",
                          "failed_paths": 0, "singular_near": 0,
                          "stages": {"in_L_special": 9, "physical": 9, "tight": 9},
                          "max_residual": 1e-16, "seconds": 0.1}] * instances}

    monkeypatch.setattr(degrees, "count_solutions", fake)
    monkeypatch.chdir(tmp_path)
    names = ["1PPP+4PPL", "3PPP+1PPL", "2PPP+2PPL+1PLL"]
    names = [n for n in names if n in degrees.REGISTRY][:2]
    assert len(names) == 2
    assert cli.main(["degrees", "--problems", *names, "--quiet"]) == 0
    rest = capsys.readouterr().out
    assert names[0] not in seen_before[0] and names[0] in seen_before[1]
    assert names[1] in rest
    assert list(tmp_path.iterdir()) == []  # no --out: nothing written
    out = tmp_path / "t6.md"
    assert cli.main(["degrees", "--problems", *names, "--quiet", "--out", str(out)]) == 0
    assert out.read_text().startswith("# Theorem 6 reproduced")


def test_degrees_certify_counts_certified_distinct_solutions(tmp_path, capsys):
    """`trifocal degrees --certify`: a real run on one instance of 3PPP+1PPL (272):
    the printed line and the report's certified column say 272."""
    out = tmp_path / "t6.md"
    assert cli.main(["degrees", "--problems", "3PPP+1PPL", "--instances", "1",
                     "--certify", "--threads", "1", "--quiet", "--out", str(out)]) == 0
    assert "certified 272" in capsys.readouterr().out
    text = out.read_text()
    assert "certified distinct per instance" in text and "1 of 1 problems" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("| 3PPP+1PPL"))
    assert row.split(" | ")[4] == "272"


# -- the summary's pieces


def test_relative_motion_and_angle_axis():
    rng = np.random.default_rng(5)
    RA, RB, RC = Rotation.random(3, random_state=7).as_matrix()
    tA, tB, tC = rng.standard_normal((3, 3))
    A = np.hstack([RA, tA[:, None]])
    # B and C move by (RB, tB), (RC, tC) relative to A: P_X = [R R_A | R t_A + t]
    B = np.hstack([RB @ RA, (RB @ tA + tB)[:, None]])
    C = np.hstack([RC @ RA, (RC @ tA + tC)[:, None]])
    (R1, t1), (R2, t2) = summary.relative_motion([A, B, C])
    assert np.allclose(R1, RB) and np.allclose(t1, tB)
    assert np.allclose(R2, RC) and np.allclose(t2, tC)
    R = Rotation.from_rotvec(np.radians(90) * np.array([0, 0.6, 0.8])).as_matrix()
    ang, axis = summary.angle_axis(R)
    assert ang == pytest.approx(90) and np.allclose(axis, [0, 0.6, 0.8])


def _result(n_real, n_complex=0, **kw):
    s_real = {"real": True, "residual": 1e-16, "cheiral": True, "warnings": [],
              "cameras": [np.eye(3, 4).tolist(),
                          np.hstack([np.eye(3), [[2], [0], [0]]]).tolist(),
                          np.hstack([np.eye(3), [[0], [3], [0]]]).tolist()]}
    s_cx = {**s_real, "real": False, "cheiral": None}
    base = {"problem": "1PPP+4PPL", "input_problem": "1PPP+4PPL", "degree": 160,
            "view_order": [0, 1, 2], "status": "complete", "warnings": [],
            "n_solutions": n_real + n_complex, "n_real": n_real,
            "solutions": [s_real] * n_real + [s_cx] * n_complex,
            "stats": {"method": "optimal", "paths": 160, "failed_paths": 0, "seconds": 0.5}}
    return {**base, **kw}


def test_summary_edge_cases():
    none = summary.solve_summary(_result(0, 4, status="no_solution"))
    assert "no real solutions" in none and "status     no_solution" in none
    relabelled = summary.solve_summary(_result(1, input_problem="4PPL+1PPP",
                                               view_order=[1, 0, 2]))
    assert "input 4PPL+1PPP, views [1, 0, 2]" in relabelled
    one = summary.solve_summary(_result(1))
    (b_row,) = [line for line in one.splitlines() if line.startswith("   1  B")]
    # pure translations: angle 0, t_B along x with |t_B| = 1, t_C along y at 1.5 |t_B|
    assert "0.0" in b_row and "[+1.000 +0.000 +0.000]" in b_row and b_row.endswith("yes")
    (c_row,) = [line for line in one.splitlines() if line.strip().startswith("C ")]
    assert "[+0.000 +1.000 +0.000]" in c_row and "1.500" in c_row
    many = summary.solve_summary(_result(60), max_rows=50)
    assert len(rows_of(many)) == 100 and "... and 10 more real solutions" in many


ESTIMATION = str(ROOT / "examples" / "estimation.json")


def test_estimate_summary_and_json_find_the_cameras(capsys):
    """examples/estimation.json is robust_instance("forward", 2026, 0, 200, 50, 1 px,
    30 % outliers, seed 1): the CLI's answer is the scene's cameras."""
    from solver_core.scenes import pose_errors_deg, robust_instance

    inst = robust_instance("forward", 2026, 0, 200, 50, 1.0, 0.3, options={"seed": 1})
    stored = json.loads(Path(ESTIMATION).read_text())
    assert stored["options"] == inst.request["options"]
    assert np.allclose(stored["intrinsics"], inst.request["intrinsics"], rtol=1e-12)
    # the scene's pixels to rounding: its rotations and projections go through BLAS,
    # whose last bits differ between CPUs (the file was written on another machine)
    for key in ("points", "lines"):
        assert np.shape(stored[key]) == np.shape(inst.request[key])
        assert np.allclose(stored[key], inst.request[key], rtol=1e-12, atol=1e-9), key
    assert cli.main(["estimate", ESTIMATION, "--quiet"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("estimation: ok (converged)")
    assert "of 200 points" in out and "of 50 lines" in out
    assert len(out.splitlines()) < 20
    assert cli.main(["estimate", ESTIMATION, "--quiet", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    cams = np.array(res["cameras"])
    assert cams.shape == (3, 3, 4)
    assert pose_errors_deg(cams, inst.scene)["max"] < 2.0
    assert np.linalg.norm(cams[1, :, 3]) == pytest.approx(1.0)
    inl = np.array(res["inliers"]["points"])
    assert not (inl & inst.outlier_points).any()
    assert res["stats"]["seed"] == 1


def test_estimate_bad_input_exits_2_naming_the_field(tmp_path, capsys):
    bad = json.loads(Path(ESTIMATION).read_text())
    bad["points"][4][2] = [1.0, "x"]
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(bad))
    assert cli.main(["estimate", str(f), "--quiet"]) == cli.EXIT_INPUT
    err = json.loads(capsys.readouterr().err)
    assert err["errors"][0]["loc"] == "points[4][2]"


def test_summary_reports_certificates():
    """With options.certify the summary says what was proven (the counts of
    stats.certificates), and nothing of the kind without it."""
    base = {"problem": "1PPP+4PPL", "degree": 160, "status": "complete", "n_solutions": 160,
            "n_real": 18, "solutions": [], "warnings": [],
            "stats": {"method": "witness", "paths": 4912, "seconds": 1.0}}
    assert "certified" not in summary.solve_summary(base)
    cert = {"unique_zero": 160, "real": 18, "non_real": 142, "real_undecided": 0,
            "excluded": 0}
    text = summary.solve_summary({**base, "certified": True,
                                  "stats": {**base["stats"], "certificates": cert}})
    assert ("certified  160 of 160 unique zeros, pairwise distinct; 18 proven real, "
            "142 proven non-real; complete and certified") in text
