from fastapi import APIRouter

from solver_core.kinds import KINDS5
from solver_core.problems import PROBLEMS, auto_method, has_start_system

from ..schemas import ProblemPublic

router = APIRouter(prefix="/v1/problems", tags=["problems"])


def _public(p) -> dict:
    counts = {k: int(c) for k, c in zip(KINDS5, p.weights) if c}
    return {"name": p.name, "counts": counts, "degree": p.degree,
            "optimal": has_start_system(p.name), "auto_method": auto_method(p)}


@router.get("", operation_id="list_problems", response_model=list[ProblemPublic])
def list_problems():
    """The 66 minimal problems (Theorem 6): counts per kind, degree, optimal solver."""
    return [_public(p) for p in PROBLEMS]
