"""Correspondence kinds: the one definition of their names, rows and codimensions
(DESIGN §1, §3). geometry, problems, payload and the service read these.

A kind names the feature in each view, in view order: "PPL" = point in A, point in B,
line in C.
"""

# The five kinds with linear constraints on T (Prop. 13), in weight-vector order: the
# canonical kinds of the 66 problems.
KINDS5 = ("PPP", "PPL", "PLP", "LLL", "PLL")

# All eight kinds, in the order used to name a user's (not yet relabelled) input.
ALL_KINDS = ("PPP", "PPL", "PLP", "LPP", "LLL", "PLL", "LPL", "LLP")

# Rows that geometry.constraint_rows returns per canonical kind (DESIGN §3, "rows").
ROWS_PER_KIND = {"PPP": 9, "PPL": 3, "PLP": 3, "LLL": 3, "PLL": 1}

# Codimension of each kind's multi-view variety; a minimal set sums to 11 (DESIGN §1).
CODIM = {"PPP": 3, "PPL": 2, "PLP": 2, "LPP": 2, "LLL": 2, "PLL": 1, "LPL": 1, "LLP": 1}

# A configuration has 11 degrees of freedom (Theorem 20): a minimal set fixes them.
DOF = 11
