"""Every numerical tolerance of the solver outside the tracker kernel, each with its reason.

The tracker's own step-control constants live with the kernel (solver_core.tracker),
where they are options or named constants. Values here were measured; results/solve.md
and README's filter section say on what.
"""

# --- endpoint filters (DESIGN §6), in the order they are applied

# Stacked-row residual of an endpoint in L_special, relative to the sizes of row and
# tensor. Loose on purpose: singular endpoints (q·q = 0) must pass too, the physical and
# tight filters decide afterwards.
L_SPECIAL_TOL = 1e-6

# |q·q| / |q|² of each quaternion must exceed both the floor and the endpoint's forward
# error (condition × backward error; the backward error is ≤ the tracker's polish_tol =
# 1e-12). Points of the non-physical loci (q·q = 0) come out at 1e-12..1e-6 depending on
# their condition; genuine solutions of real data were seen down to q·q/|q|² = 1.6e-8.
PHYSICAL_TOL = 1e-10
PHYSICAL_ERROR = 1e-12
# both quaternions this close to isotropic: the T ≡ 0 family (its stalled points carry
# condition estimates of only 1e2..1e7, so the forward-error rule alone admits them).
# Measured: two such points of a witness run at max(q·q/|q|²) = 1.6e-6 and 1.8e-6
# (condition 1e3, tight residuals 7e-16 and 1e-12, no Krawczyk certificate; 1e-6 let
# them through as an "excess" set), against ≥ 5.3e-4 for every one of 136,576
# certified solutions (126 scenes of the 63 optimal-method problems).
BOTH_ISOTROPIC_TOL = 1e-5

# Tight Theorem 8 residual of a solution: true solutions sit near 1e-14, spurious
# near-solutions at 1e-9..1e-7 (DESIGN §10: 1e-6 kept 166 of 160).
TIGHT_TOL = 1e-10
# Endpoint condition above this: singular, not a solution. Spurious near-solutions with
# tight residuals 1e-13..1e-11 even after refinement all sat at condition ≥ 1e12.
SOLUTION_COND_MAX = 1e10

# Two solutions are the same when their normalised configurations (R2, R3, t2, t3: 24
# entries) agree to this, relative to max(1, |entry|). Ill-conditioned solutions
# (condition ~1e7) of real data agree across runs to ~1e-9 only; distinct ones measured
# on the benchmark differ by ≥ 1.2e-6 (the closest cluster, 2PPP+2LLL+1PLL).
DISTINCT_TOL = 1e-6

# Two points of a generic slice are the same when their chart coordinates agree to this
# (monodromy, the witness set): generic points are well separated and well conditioned;
# the stored set of 4912 is distinct at this tolerance (trifocal witness verify).
DISTINCT_CHART_TOL = 1e-7
# The same on a start system (random complex data of one problem, not a generic slice):
# its solutions include ill-conditioned ones (condition 1e8..1e10, which polish to
# ~1e-12 only), so the looser tolerance of the configurations is kept; the committed
# certificates were made with it.
START_DISTINCT_TOL = 1e-6

# Trace test of a witness set (DESIGN §5): |c(1) − 2c(0) + c(−1)| relative to the size
# of the centroids (the stored set: 4.0e-14; it must fail when one point is removed).
TRACE_TOL = 1e-8
# Backward error of every stored witness point on its slice, and the patch residual of
# the stored points (the tracker polishes to a backward error ≤ 1e-12).
WITNESS_RESIDUAL_TOL = 1e-10
PATCH_TOL = 1e-12
# Φ(x) this small relative to |x|³: x is on the T ≡ 0 family, which solves every slice.
DEGENERATE_PHI_TOL = 1e-8

# Realness: max |imaginary part| of the normalised R2, R3 and t.
REAL_TOL = 1e-8

# --- data checks and warnings

# Singular values of the stacked Prop. 13 rows below this (relative to the largest) are
# zero: a rank below 11 + #PPP means degenerate data (duplicated, coincident).
RANK_TOL = 1e-10
# |l·e| / (|l||e|) or |x × e| / (|x||e|) below this: a feature at an epipole (Lemma 10).
EPIPOLE_TOL = 1e-8
# σ3/σ1 of the stacked unit centres below this: nearly collinear centres (Theorem 8 may
# not cut out the multi-view variety).
CENTRES_TOL = 1e-6
# t·t below this times |t|²: an isotropic translation, normalised by its Hermitian norm.
ISOTROPIC_T_TOL = 1e-12
# A triangulated point (or an image point) whose w is below this times its largest
# entry is at infinity (no depth, no cheirality vote; projected to unit norm instead).
AT_INFINITY_W_TOL = 1e-12
# Cofactors of a 3×4 camera below this times |P|³: the camera has rank < 3 and its
# centre is taken from an SVD null vector instead.
RANK_DEFICIENT_CAMERA_TOL = 1e-14

# --- start systems (solver_core.start_build)

# |q·q| / |q|² of a genuine start solution: random complex data never puts a solution
# near the non-physical locus, so the certificate keeps a fixed margin.
START_PHYSICAL_TOL = 1e-6
# Gauss–Newton residual of a genuine point after refinement on all rows (start data are
# generic: exact isolated solutions sharpen to ~1e-16).
START_GENUINE_RESIDUAL = 1e-13
# Residual of the stored points after loading and polishing: ill-conditioned solutions
# polish to ~1e-12 only; above this, points and data do not belong together.
START_LOAD_RESIDUAL = 1e-10
# Residual of every start point in a verification (recomputed certificate).
START_VERIFY_RESIDUAL = 1e-12
