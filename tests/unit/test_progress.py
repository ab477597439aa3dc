"""Progress of a running solve: paths done of total per strategy of the ladder, from
the tracker's chunks (solver_core.solve progress=, tracker.PROGRESS_CHUNK)."""

import numpy as np

from solver_core.solve import solve


def test_progress_counts_every_path_and_changes_nothing():
    payload = {"correspondences": [
        {"type": "PPP", "views": [[0.61, 0.85, 0.59], [0.46, 0.57, 0.18], [0.69, 0.45, 0.18]]},
        {"type": "PPL", "views": [[0.50, 0.65, 0.84], [0.54, 0.83, 0.67], [0.27, 0.89, 0.13]]},
        {"type": "PPL", "views": [[0.89, 0.34, 0.11], [0.71, 0.67, 0.71], [0.33, 0.82, 0.68]]},
        {"type": "PPL", "views": [[0.63, 0.92, 0.98], [0.32, 0.55, 0.69], [0.36, 0.15, 0.14]]},
        {"type": "PPL", "views": [[0.29, 0.69, 0.49], [0.69, 0.99, 0.68], [0.65, 0.85, 0.69]]},
    ], "options": {"method": "optimal", "seed": 3}}
    seen = []
    with_progress = solve(payload, progress=lambda s, d, n: seen.append((s, int(d), n)))
    plain = solve(payload)
    assert with_progress.status == plain.status
    assert len(with_progress.solutions) == len(plain.solutions)
    a = np.array([s.key() for s in with_progress.solutions])
    b = np.array([s.key() for s in plain.solutions])
    assert np.allclose(a, b)
    first = [x for x in seen if x[0] == "optimal"]
    assert first[0] == ("optimal", 0, 160) and first[-1] == ("optimal", 160, 160)
    done = [d for _, d, _ in first]
    assert done == sorted(done) and len(done) == 1 + -(-160 // 128)
