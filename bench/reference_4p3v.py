"""Reference: the learned 4p3v solver of Hruby, Duff, Leykin, Pajdla, "Learning to solve
hard minimal problems" (CVPR 2022; github.com/petrhruby97/learning_minimal, 4p3v/), timed
on held-out scenes of OUR generator (solver_core.scenes), with THEIR trained model
(4p3v/model: anchors.txt, nn.txt, trainParam.txt) and THEIR `evaluate` binary.

Per sample: one scene sample_scene(family, rng), four points scene.sample_points(4, rng),
converted exactly as their data_sampler.cxx converts four points of a COLMAP model seen by
three images: each view's image points are put on the unit sphere and rotated so that the
centroid of the four goes to (0,0,1) and the point farthest from it, over all views, goes
onto the +x axis in every view; the view holding that farthest point becomes view 3, the
other two are ordered by the same point's angle (the larger one is view 2); the points are
ordered by their angle about the centroid in view 3, the farthest last. Line format (their
README): u1..u4 v1..v4 of view 1, then view 2, then view 3 (24 numbers, rotated calibrated
coordinates), the 12 depths in the rotated cameras in the same order, and l = 0.

`evaluate` feeds the 24 numbers unchanged to their MLP (24-100x6-135, PReLU), takes the
argmax over classes 1..134 (class 0, the trash bin, ignored) as the anchor, tracks one
homotopy path from that anchor, and counts a success when track() ends with status 2 and
sum_{j<11} (x_j - gt_j)^2 <= 1e-4 (trainParam line 9), x = the 11 depth ratios d_j/d_1
(l is not compared). Its "Time" = sum over problems of (MLP + track) µs, each truncated to
whole µs, divided by the number of problems: µs per attempt (one anchor, one path).

Checks (reported under "checks"): (1) their own data_sampler binary, run on a COLMAP model
written from our cameras and points, gives the same lines as our conversion; (2) the
ground truth is a root of their homotopy system (max |H| at t = 0 and 1, with a wrong
pairing as negative control) and tracking from the ground truth to its own problem passes
their success test (harness.cxx, built out of tree, includes their evaluate.cxx and
homotopy.hxx unchanged); samples with all four points on one plane are counted apart:
their 12x12 Jacobian is singular at every such ground truth (sigma_min/sigma_max ~ 1e-17)
and "noncoplanar" repeats evaluate without them; (3) their unmodified evaluate, given a
model whose 134 anchors are all the problem itself, reports success; (4) our pixels,
calibrated, equal the direct projections.

Timings: --repeats runs each, interleaved; the fastest reported, and the median. The harness also
times their evaluate loop as one block (problems preloaded, no per-attempt truncation)
and the MLP alone: "harness" in the output.

Build the reference first (bench/reference_4p3v.md). Run single-threaded, e.g.
  taskset -c 1 python bench/reference_4p3v.py --n 2000 --seed 1 --out results/reference_4p3v.json
"""

import hashlib
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

from solver_core import scenes  # noqa: E402
from solver_core.geometry import rotation_to_quaternion  # noqa: E402

CXXFLAGS = ["-std=c++17", "-O3", "-DNDEBUG", "-march=native", "-ffast-math", "-mavx",
            "-mfma"]  # their CMakeLists' Release flags
HARNESS = r"""// Out-of-tree harness for the 4p3v reference (learning_minimal). It reuses their code
// unchanged: evaluate.cxx is #included with its main() renamed, so load_anchors,
// load_NN, load_settings, track and evaluate_HxH are theirs. Two modes:
//   check FILE PARAM        per problem: max |H(gt; p -> p)| at t=0 and t=1 (the
//                           ground truth must be a root of their system), the same for
//                           a wrong pairing (gt of problem i+1 on problem i, a
//                           negative control), and track(start = gt, p -> p): status
//                           and their squared-difference test against gt.
//   time FILE MODEL PARAM   their evaluate loop (MLP argmax over classes 1.., track,
//                           status == 2 && diff <= corr_thresh), problems preloaded,
//                           the whole loop timed once with steady_clock (evaluate
//                           itself truncates every attempt to whole µs); then the
//                           MLP alone, timed the same way.
#define main lhc_evaluate_main
#include "evaluate.cxx"
#undef main
#include <array>
#include <cstring>

static int load_problems(const std::string &file, std::vector<std::array<double,24>> &P,
                         std::vector<std::array<double,12>> &G)
{
    std::ifstream f(file);
    if(!f.good()) return -1;
    int n; f >> n;
    P.resize(n); G.resize(n);
    for(int i=0;i<n;++i)
    {
        for(int j=0;j<24;++j) f >> P[i][j];
        double d0; f >> d0;
        for(int j=0;j<11;++j) { double u; f >> u; G[i][j] = u/d0; }  // as evaluate.cxx
        f >> G[i][11];
    }
    return n;
}

static double residual(const double *gt, const double *p, const double *q, double t)
{
    double x[13], params[48], y[156];
    std::memcpy(x, gt, 12*sizeof(double)); x[12] = t;
    std::memcpy(params, p, 24*sizeof(double)); std::memcpy(params+24, q, 24*sizeof(double));
    evaluate_HxH(x, params, y);
    double m = 0;
    for(int i=144;i<156;++i) m = std::max(m, std::fabs(y[i]));
    return m;
}

int main(int argc, char **argv)
{
    if(argc < 4) { std::cerr << "harness check FILE PARAM | time FILE MODEL PARAM\n"; return 2; }
    std::string mode(argv[1]);
    std::vector<std::array<double,24>> P; std::vector<std::array<double,12>> G;
    int n = load_problems(argv[2], P, G);
    if(n <= 0) { std::cerr << "no problems\n"; return 2; }
    track_settings settings;
    if(!load_settings(argv[mode=="check" ? 3 : 4], settings)) return 2;
    if(mode == "check")
    {
        std::cout << std::setprecision(6);
        for(int i=0;i<n;++i)
        {
            int k = (i+1)%n;
            double r0 = residual(G[i].data(), P[i].data(), P[i].data(), 0.0);
            double r1 = residual(G[i].data(), P[i].data(), P[i].data(), 1.0);
            double rw = residual(G[k].data(), P[i].data(), P[i].data(), 0.0);
            double params[48], start[12], sol[12]; int steps;
            std::memcpy(params, P[i].data(), 24*sizeof(double));
            std::memcpy(params+24, P[i].data(), 24*sizeof(double));
            std::memcpy(start, G[i].data(), 12*sizeof(double));
            int status = track(settings, start, params, sol, &steps);
            double diff = 0;
            for(int a=0;a<11;++a) diff += (sol[a]-G[i][a])*(sol[a]-G[i][a]);
            std::cout << r0 << " " << r1 << " " << rw << " " << status << " " << diff << " "
                      << (status==2 && diff <= settings.corr_thresh_) << "\n";
        }
        return 0;
    }
    std::string model(argv[3]);
    std::vector<std::vector<Float>> anchors, start_a, depths_a;
    std::streambuf *old = std::cout.rdbuf(nullptr);  // silence their loaders' prints
    bool ok = load_anchors(model+"/anchors.txt", anchors, start_a, depths_a);
    std::vector<std::vector<float>> ws, bs, ps; std::vector<int> a_, b_;
    load_NN(model, ws, bs, ps, a_, b_);
    std::cout.rdbuf(old);
    if(!ok) return 2;
    int layers = b_.size();
    std::vector<int> choice(n);
    auto mlp = [&](int i) {  // evaluate.cxx's MLP and argmax, as written there
        float orig[24];
        for(int a=0;a<24;++a) orig[a] = (float)P[i][a];
        Eigen::Map<Eigen::VectorXf> input_n2(orig,24);
        Eigen::VectorXf input_ = input_n2;
        Eigen::VectorXf output_;
        for(int l=0;l<layers;++l)
        {
            float * ws_ = &ws[l][0]; float * bs_ = &bs[l][0]; float * ps_ = &ps[l][0];
            typedef Eigen::Matrix<float,Eigen::Dynamic,Eigen::Dynamic,Eigen::RowMajor> M;
            const Eigen::Map<const M, Eigen::Aligned> weights =
                Eigen::Map<const M, Eigen::Aligned>(ws_,a_[l],b_[l]);
            const Eigen::Map<const Eigen::VectorXf> bias =
                Eigen::Map<const Eigen::VectorXf>(bs_,a_[l]);
            output_ = weights*input_+bias;
            if(l==layers-1) break;
            const Eigen::Map<const Eigen::VectorXf> prelu =
                Eigen::Map<const Eigen::VectorXf>(ps_,a_[l]);
            input_ = output_.cwiseMax(output_.cwiseProduct(prelu));
        }
        double best = -1000; int p = 0;
        for(int j=1;j<a_[layers-1];++j) if(output_(j) > best) { best = output_(j); p = j; }
        return p-1;
    };
    int succ = 0, tracked = 0, converged = 0;
    static double solution[12];
    auto t1 = std::chrono::steady_clock::now();
    for(int i=0;i<n;++i)
    {
        int p = mlp(i);
        choice[i] = p;
        if(p == -1) continue;
        double params[48], start[12]; int num_steps;
        for(int a=0;a<24;a++) { params[a] = anchors[p][a]; params[a+24] = P[i][a]; }
        for(int a=0;a<12;++a) start[a] = start_a[p][a];
        int status = track(settings, start, params, solution, &num_steps);
        ++tracked;
        if(status == 2)
        {
            ++converged;
            double diff = 0;
            for(int a=0;a<11;a++) diff += (solution[a]-G[i][a])*(solution[a]-G[i][a]);
            if(diff <= settings.corr_thresh_) ++succ;
        }
    }
    auto t2 = std::chrono::steady_clock::now();
    volatile int sink = 0;
    for(int i=0;i<n;++i) sink += mlp(i);
    auto t3 = std::chrono::steady_clock::now();
    std::cout << "n " << n << " tracked " << tracked << " converged " << converged
              << " succ " << succ
              << " loop_ns " << std::chrono::duration_cast<std::chrono::nanoseconds>(t2-t1).count()
              << " mlp_ns " << std::chrono::duration_cast<std::chrono::nanoseconds>(t3-t2).count()
              << " anchors " << anchors.size() << "\n";
    return 0;
}
"""


# ----------------------------------------------------------------------------------
# data_sampler.cxx, ported (normalize, order_points, the output loop of main)
# ----------------------------------------------------------------------------------

def _order_points(P, ix):
    """order_points(): perm4[j] = old index of new point j, the farthest point last."""
    two_pi = 2 * np.arccos(-1.0)
    a1 = np.arctan2(P[ix][1], P[ix][0])
    if a1 < 0:
        a1 += two_pi
    angles = [7.0] * 4
    for i in range(4):
        if i == ix:
            continue
        cur = np.arctan2(P[i][1], P[i][0])
        if cur < 0:
            cur += two_pi
        ang = cur - a1
        if ang < 0:
            ang += two_pi
        angles[i] = ang
    perm4 = [0, 0, 0, ix]
    for i in range(3):
        best, nxt = 7.0, -1
        for j in range(4):
            if angles[j] < best:
                nxt, best = j, angles[j]
        perm4[i] = nxt
        angles[nxt] = 7.0
    return perm4


def _normalize(U):
    """normalize(): U = 3 views x 4 homogeneous image points. Returns (C, perm3, perm4):
    C[new view] the rotation applied to that view, perm3[old view] = new view,
    perm4[new point] = old point."""
    S = [[u / np.linalg.norm(u) for u in view] for view in U]
    cen = []
    for view in S:
        c = 0.25 * (view[0] + view[1] + view[2] + view[3])
        cen.append(c / np.linalg.norm(c))
    best, ix, view = 99999999.0, None, None
    for i in range(4):
        for v in range(3):  # P, Q, R in this order, strict <, as in the C++
            ang = S[v][i] @ cen[v]
            if ang < best:
                best, ix, view = ang, i, v
    others = [v for v in range(3) if v != view]  # ascending, as the C++ branches
    a, b = (S[o][ix] @ cen[o] for o in others)
    second, first = (others[0], others[1]) if a < b else (others[1], others[0])
    ZZ = np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])
    rots = []
    for v in range(3):
        z0 = cen[v] / np.linalg.norm(cen[v])
        z1 = np.cross(z0, S[v][ix])
        z1 = z1 / np.linalg.norm(z1)
        z2 = np.cross(z0, z1)
        z2 = z2 / np.linalg.norm(z2)
        rots.append(ZZ @ np.column_stack([z0, z1, z2]).T)
    rotated = [rots[view] @ s for s in S[view]]
    rotated = [r / r[2] for r in rotated]
    perm3 = [0, 0, 0]
    perm3[first], perm3[second], perm3[view] = 0, 1, 2
    perm4 = _order_points(rotated, ix)
    return [rots[first], rots[second], rots[view]], perm3, perm4


def reference_line(cams, X):
    """Their 37 numbers for four 3D points X (4,3) seen by calibrated cameras [R|t]."""
    cams = [np.asarray(P, dtype=float) for P in cams]
    U = [[(P[:, :3] @ x + P[:, 3]) for x in X] for P in cams]
    U = [[np.append(u[:2] / u[2], 1.0) for u in view] for view in U]  # hnormalized
    C, perm3, perm4 = _normalize(U)
    old = [perm3.index(v) for v in range(3)]  # ix[new] = old view
    problem, depths = np.zeros(24), np.zeros(12)
    for a in range(4):
        Xa = X[perm4[a]]
        for v in range(3):
            P = cams[old[v]]
            p = C[v] @ (P[:, :3] @ Xa + P[:, 3])
            depths[a + 4 * v] = p[2]
            problem[a + 8 * v] = p[0] / p[2]
            problem[a + 4 + 8 * v] = p[1] / p[2]
    return np.concatenate([problem, depths, [0.0]])


def write_problems(path, lines):
    with open(path, "w") as f:
        f.write(f"{len(lines)}\n")
        for line in lines:
            f.write(" ".join(f"{x:.17g}" for x in line) + "\n")


# ----------------------------------------------------------------------------------
# Samples from our scenes
# ----------------------------------------------------------------------------------

def samples(family, n, seed):
    """n (cams, X (4,3), max pixel-path discrepancy): sample i is the scene
    scenes.scenes(family, seed, n)[i] (drawn from scene_rng(seed, family, i)) and four
    points drawn next from the same generator."""
    out = []
    for i in range(n):
        rng = scenes.scene_rng(seed, family, i)
        scene = scenes.sample_scene(family, rng)
        X = np.asarray(scene.sample_points(4, rng), dtype=float)
        px = np.asarray(scene.project_points(X), dtype=float)  # (4, 3, 2)
        dev = 0.0
        for v, P in enumerate(scene.cams):
            P = np.asarray(P, dtype=float)
            x = np.asarray(scene.calibrate_points(px[:, v], v), dtype=float)
            y = X @ P[:, :3].T + P[:, 3]
            dev = max(dev, float(np.abs(x[:, :2] - y[:, :2] / y[:, 2:]).max()))
        out.append((scene.cams, X, dev))
    return out


# ----------------------------------------------------------------------------------
# Their binaries
# ----------------------------------------------------------------------------------

def _run(cmd, cpu):
    if cpu is not None:
        cmd = ["taskset", "-c", str(cpu)] + cmd
    return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout


def build_harness(source, work):
    digest = hashlib.sha256((HARNESS + str(source)).encode()).hexdigest()[:12]
    exe = work / f"harness-{digest}"
    if not exe.exists():
        src = work / "harness.cxx"
        src.write_text(HARNESS)
        subprocess.run(["g++", *CXXFLAGS, "-I/usr/include/eigen3", f"-I{source}/src",
                        str(src), "-o", str(exe)], check=True, capture_output=True)
    return exe


def parse_evaluate(out):
    m_a = re.search(r"^(\d+) anchors", out, re.M)
    m_s = re.search(r"^(\d+) successful problems out of (\d+)", out, re.M)
    m_t = re.search(r"^Time ([-+0-9.eE]+|nan|inf)", out, re.M)
    m_tr = re.search(r"^Time of tracking (\d+)", out, re.M)
    return {"anchors": int(m_a.group(1)), "succ": int(m_s.group(1)),
            "n": int(m_s.group(2)), "us_per_attempt": float(m_t.group(1)),
            "tracking_us_total": int(m_tr.group(1))}


def parse_harness(out):
    tok = out.split()
    return {tok[i]: int(tok[i + 1]) for i in range(0, len(tok) - 1, 2)}


def colmap_model(folder, cams, X):
    """cameras/images/points3D.txt that data_sampler's load_model parses (pixel
    observations are parsed but unused: it reprojects the 3D points)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        "# Number of cameras: 1\n1 PINHOLE 1000 1000 1000 1000 500 500\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {len(cams)}, mean observations per image: {len(X)}"]
    for i, P in enumerate(cams):
        P = np.asarray(P, dtype=float)
        q = rotation_to_quaternion(P[:, :3])
        lines.append(" ".join([str(i + 1), *(f"{v:.17g}" for v in (*q, *P[:, 3])), "1",
                               f"im{i}.png"]))
        lines.append(" ".join(f"0 0 {j + 1}" for j in range(len(X))))
    (folder / "images.txt").write_text("\n".join(lines) + "\n")
    pts = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
           f"# Number of points: {len(X)}, mean track length: {len(cams)}"]
    for j, x in enumerate(X):
        pts.append(" ".join([str(j + 1), *(f"{v:.17g}" for v in x), "0 0 0 0",
                             *(f"{i + 1} {j}" for i in range(len(cams)))]))
    (folder / "points3D.txt").write_text("\n".join(pts) + "\n")


def check_data_sampler(source, work, smp, cpu):
    """Max relative difference between our lines and their data_sampler's (which samples
    the 4 points in random order; its canonical order must undo that)."""
    worst, lines_seen, scenes_seen = 0.0, 0, 0
    for k, (cams, X, _) in enumerate(smp):
        folder = work / f"colmap{k}"
        colmap_model(folder, cams, X)
        out = _run([str(source / "bin" / "data_sampler"), str(folder), "200"], cpu)
        ours = reference_line(cams, X)
        rows = [np.array(s.split(), dtype=float) for s in out.strip().splitlines()]
        if rows:
            scenes_seen += 1
        for row in rows:
            lines_seen += 1
            scale = np.maximum(1.0, np.abs(ours))
            scale[24:36] = np.abs(ours[24:36])
            worst = max(worst, float(np.max(np.abs(row - ours) / scale)))
    return {"scenes": scenes_seen, "lines": lines_seen, "max_rel_diff": worst}


def coplanar(lines, tol=1e-9):
    """Whether the four points are coplanar: |det(X2-X1, X3-X1, X4-X1)| / (longest edge
    from X1)^3 <= tol, X from view 1's depths (planar families put 60 % of points on the
    ground or a facade, so some samples have all four on one plane)."""
    L = np.asarray(lines)
    d = L[:, 24:28]
    X = np.stack([L[:, 0:4] * d, L[:, 4:8] * d, d], axis=2)
    E = X[:, 1:] - X[:, :1]
    return np.abs(np.linalg.det(E)) <= tol * np.linalg.norm(E, axis=2).max(axis=1) ** 3


def check_roots(harness, problems_file, params, lines):
    out = _run([str(harness), "check", str(problems_file), str(params)], None)
    r = np.array([row.split() for row in out.strip().splitlines()], dtype=float)
    assert len(r) == len(lines)
    ok, flat = r[:, 5] == 1, coplanar(lines)
    return {"problems": len(lines), "max_abs_H_at_gt": float(r[:, :2].max()),
            "min_abs_H_wrong_gt": float(r[:, 2].min()),
            "track_gt_to_itself_pass": int(ok.sum()),
            "track_gt_to_itself_fail_coplanar": int((~ok & flat).sum()),
            "track_gt_to_itself_fail_other": int((~ok & ~flat).sum()),
            "coplanar_samples": int(flat.sum())}


def check_self_anchor(source, model, params, lines, work, cpu):
    """Their evaluate with anchors.txt = 134 copies of the problem: must succeed."""
    passed = 0
    d = work / "self_anchor"
    d.mkdir(exist_ok=True)
    shutil.copy(model / "nn.txt", d / "nn.txt")
    for line in lines:
        write_problems(d / "anchors.txt", [line] * 134)
        write_problems(d / "one.txt", [line])
        r = parse_evaluate(_run([str(source / "bin" / "evaluate"), str(d / "one.txt"),
                                 str(d), str(params)], cpu))
        passed += r["succ"]
    return {"problems": len(lines), "succ": passed}


def main():
    ap = parser(__doc__, n=2000, seed=1, source="/tmp/learning_minimal/4p3v",
                work="/tmp/reference_4p3v_work", cpu=-1, checks=20, repeats=9)
    ap.add_argument("--families", nargs="*", default=None,
                    help="default: solver_core.scenes.ALL_FAMILIES (wide is shifted)")
    args = ap.parse_args()
    source = Path(args.source).resolve()
    model, params = source / "model", source / "model" / "trainParam.txt"
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    cpu = None if args.cpu < 0 else args.cpu
    families = args.families or list(scenes.ALL_FAMILIES)
    harness = build_harness(source, work)
    repo = subprocess.run(["git", "-C", str(source), "rev-parse", "HEAD"],
                          capture_output=True, text=True).stdout.strip() or None
    cpu_name = next((ln.split(":", 1)[1].strip() for ln in
                     Path("/proc/cpuinfo").read_text().splitlines()
                     if ln.startswith("model name")), None)
    result = {"reference": {"repo": "petrhruby97/learning_minimal", "commit": repo,
                            "source": str(source), "trainParam": params.read_text()
                            .split("\n")[8].strip(), "cxxflags": " ".join(CXXFLAGS)},
              "scenes_sha256": hashlib.sha256(Path(scenes.__file__).read_bytes())
              .hexdigest()[:12],
              "cpu": cpu_name, "pinned_cpu": cpu, "n": args.n, "seed": args.seed,
              "families": {}}
    for family in families:
        t0 = time.perf_counter()
        smp = samples(family, args.n, args.seed)
        lines = [reference_line(cams, X) for cams, X, _ in smp]
        t_gen = time.perf_counter() - t0
        fam_dir = work / family
        fam_dir.mkdir(exist_ok=True)
        pfile = fam_dir / "test_data.txt"
        write_problems(pfile, lines)
        evs, hvs = [], []
        for _ in range(args.repeats):  # interleaved, so a busy spell hits both alike
            evs.append(parse_evaluate(_run([str(source / "bin" / "evaluate"), str(pfile),
                                            str(model), str(params)], cpu)))
            hvs.append(parse_harness(_run([str(harness), "time", str(pfile), str(model),
                                           str(params)], cpu)))
        assert len({e["succ"] for e in evs} | {h["succ"] for h in hvs}) == 1
        ev = min(evs, key=lambda e: e["us_per_attempt"])  # least disturbed run
        hv = min(hvs, key=lambda h: h["loop_ns"])
        rate = ev["succ"] / ev["n"]
        flat = coplanar(lines)
        nc = None
        if flat.any():
            write_problems(fam_dir / "noncoplanar.txt", [ln for ln, f in zip(lines, flat)
                                                         if not f])
            e = parse_evaluate(_run([str(source / "bin" / "evaluate"),
                                     str(fam_dir / "noncoplanar.txt"), str(model),
                                     str(params)], cpu))
            nc = {"n": e["n"], "success_rate": e["succ"] / e["n"],
                  "us_per_attempt": e["us_per_attempt"]}
        depths = np.array([ln[24:36] for ln in lines])
        result["families"][family] = {
            "n": ev["n"], "success_rate": rate, "succ": ev["succ"],
            "anchors": ev["anchors"],
            "us_per_attempt": ev["us_per_attempt"],
            "us_per_correct": ev["us_per_attempt"] / rate if rate else None,
            "us_per_attempt_median": float(np.median([e["us_per_attempt"] for e in evs])),
            "noncoplanar": nc,
            "harness": {"succ": hv["succ"], "converged": hv["converged"],
                        "us_per_attempt": hv["loop_ns"] / 1e3 / hv["n"],
                        "us_per_correct": hv["loop_ns"] / 1e3 / hv["succ"]
                        if hv["succ"] else None,
                        "us_mlp": hv["mlp_ns"] / 1e3 / hv["n"],
                        "us_per_attempt_median": float(np.median(
                            [h["loop_ns"] / 1e3 / h["n"] for h in hvs]))},
            "checks": {
                "data_sampler": check_data_sampler(source, fam_dir, smp[:args.checks],
                                                   cpu),
                "roots": check_roots(harness, pfile, params, lines),
                "self_anchor_evaluate": check_self_anchor(
                    source, model, params, lines[:args.checks], fam_dir, cpu),
                "pixels_vs_projection_max": max(d for _, _, d in smp),
                "min_depth": float(depths.min()),
            },
            "generate_s": round(t_gen, 2),
        }
    emit(result, args.out)


if __name__ == "__main__":
    main()
