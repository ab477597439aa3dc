"""What a solve returns: Solution and SolveResult, and their pinned JSON (README,
"Output")."""

from dataclasses import dataclass, field

import numpy as np

from .cameras import reference_camera


@dataclass
class Solution:
    """One configuration in the canonical view order (A = [I | 0])."""

    R2: np.ndarray
    R3: np.ndarray
    t2: np.ndarray
    t3: np.ndarray
    real: bool
    residual: float
    cheiral: bool | None = None
    warnings: list = field(default_factory=list)
    x: np.ndarray | None = None  # the refined endpoint (q2, q3, t2, t3) on the chart
    path: int = -1  # index of the path (start point) that produced it
    certified: dict | None = None  # the interval certificate (options.certify), JSON

    def cameras(self):
        return (reference_camera(), np.hstack([self.R2, self.t2[:, None]]),
                np.hstack([self.R3, self.t3[:, None]]))

    def key(self):
        """R2, R3, t2, t3 as one 24-vector: what distinctness and comparisons use."""
        return np.concatenate([self.R2.ravel(), self.R3.ravel(), self.t2, self.t3])


def solution_keys(sols):
    """(n, 24) keys of the solutions (Solution.key)."""
    return np.array([s.key() for s in sols])


@dataclass
class SolveResult:
    """Everything a solve produced; to_json() is the pinned output format."""

    problem: str
    input_problem: str
    degree: int
    view_order: tuple
    status: str
    warnings: list
    solutions: list  # Solution, real ones first
    stages: dict
    stats: dict
    versions: dict
    real_only: bool = False
    certified: bool | None = None  # options.certify: deg(w) distinct certified solutions

    @property
    def n_solutions(self):
        return len(self.solutions)

    @property
    def n_real(self):
        return sum(1 for s in self.solutions if s.real)

    def user_cameras(self, sol):
        """The solution's three cameras in the user's view order."""
        cams = sol.cameras()
        out = [None, None, None]
        for k, user_view in enumerate(self.view_order):
            out[user_view] = cams[k]
        return out

    def _user_cameras_all(self, sols):
        """(n, 3, 3, 4) complex: every solution's cameras in the user's view order, in
        one array (to_json converts them with one tolist)."""
        P = np.zeros((len(sols), 3, 3, 4), complex)
        P[:, 0, :, :3] = np.eye(3)
        P[:, 1, :, :3] = [s.R2 for s in sols]
        P[:, 1, :, 3] = [s.t2 for s in sols]
        P[:, 2, :, :3] = [s.R3 for s in sols]
        P[:, 2, :, 3] = [s.t3 for s in sols]
        out = np.empty_like(P)
        out[:, list(self.view_order)] = P
        return out

    def to_json(self):
        kept = [s for s in self.solutions if s.real or not self.real_only]
        cams = self._user_cameras_all(kept) if kept else np.zeros((0, 3, 3, 4), complex)
        re, im = cams.real.tolist(), cams.imag.tolist()
        sols = []
        for s, r, i in zip(kept, re, im):
            sols.append({
                "real": bool(s.real),
                "cameras": r,
                "cameras_imag": None if s.real else i,
                "residual": float(s.residual),
                "cheiral": s.cheiral,
                "warnings": list(s.warnings),
            })
            if s.certified is not None:  # only with options.certify (pinned keys stay)
                sols[-1]["certified"] = dict(s.certified)
        out = {
            "problem": self.problem,
            "input_problem": self.input_problem,
            "degree": self.degree,
            "view_order": list(self.view_order),
            "status": self.status,
            "warnings": list(self.warnings),
            "n_solutions": self.n_solutions,
            "n_real": self.n_real,
            "solutions": sols,
            "stages": dict(self.stages),
            "stats": dict(self.stats),
            "versions": dict(self.versions),
        }
        if self.certified is not None:
            out["certified"] = bool(self.certified)
        return out
