"""How close to the non-physical locus genuine solutions sit: for scenes of every
problem the optimal method solves (degree ≤ AUTO_OPTIMAL_MAX_DEGREE), certified solves
(Krawczyk) and each solution's isotropies q·q/|q|² of both quaternions. The physical
filter drops endpoints with both isotropies ≤ BOTH_ISOTROPIC_TOL (the T ≡ 0 family):
this measures the margin on the genuine side. Prints JSON: the smallest max(iso2,
iso3) of a certified solution, the counts below thresholds, the statuses.

    python bench/isotropy_sweep.py --scenes 2 --out results/isotropy.json
"""

import time
import zlib

import numpy as np
from common import emit, parser

from solver_core.filters import isotropy
from solver_core.geometry import synthetic_scene
from solver_core.problems import AUTO_OPTIMAL_MAX_DEGREE, PROBLEMS
from solver_core.solve import solve_canonical
from solver_core.tolerances import BOTH_ISOTROPIC_TOL


def main():
    args = parser(__doc__, scenes=2).parse_args()
    both, statuses, uncertified, t0 = [], {}, 0, time.perf_counter()
    problems = [p for p in PROBLEMS if p.degree <= AUTO_OPTIMAL_MAX_DEGREE]
    for p in problems:
        for k in range(args.scenes):
            seed = zlib.crc32(f"{p.name}/{k}".encode())  # the scene's and the solve's
            rng = np.random.default_rng(seed)
            scene = synthetic_scene(rng)
            corr = [scene.correspondence(kind, rng) for kind in p.kinds]
            res = solve_canonical(p, corr, seed=seed, method="auto", certify=True)
            statuses[res.status] = statuses.get(res.status, 0) + 1
            for s in res.solutions:
                if not s.certified["unique_zero"]:
                    uncertified += 1
                    continue
                q = s.x[None]
                both.append(max(isotropy(q[:, 0:4])[0], isotropy(q[:, 4:8])[0]))
    both = np.array(both)
    emit({"scenes": len(problems) * args.scenes, "problems": len(problems),
          "statuses": statuses, "certified_solutions": int(len(both)),
          "uncertified_solutions": uncertified,
          "both_isotropic_tol": BOTH_ISOTROPIC_TOL,
          "smallest_max_isotropy": float(both.min()) if len(both) else None,
          "below": {f"{e:g}": int((both < e).sum()) for e in (1e-5, 1e-4, 1e-3, 1e-2, 1e-1)},
          "seconds": round(time.perf_counter() - t0, 1)}, args.out)


if __name__ == "__main__":
    main()
