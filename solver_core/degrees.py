"""Reproduce Theorem 6: solve random complex instances of each problem and count.

Random complex data is generic with probability 1, so the number of solutions found
must equal the algebraic degree in the paper's table on every instance.
"""

import zlib

import numpy as np

from .problems import PROBLEMS, REGISTRY
from .provenance import provenance
from .solve import solve_canonical
from .tolerances import SOLUTION_COND_MAX, TIGHT_TOL


def random_complex_instance(problem, rng):
    """Canonical (kind, views) with complex Gaussian points and lines."""
    return [(k, tuple(rng.standard_normal(3) + 1j * rng.standard_normal(3) for _ in range(3)))
            for k in problem.kinds]


def instance_seed(seed, problem, i):
    """Seed of instance i of a problem: reruns of one row reproduce it exactly."""
    return zlib.crc32(f"{seed}:{problem.name}:{i}".encode())


def count_solutions(problem, instances=2, seed=0, threads=None, certify=False):
    """One row of the reproduction: found counts and diagnostics per instance; with
    certify, the interval certificates' count of distinct unique zeros (certified) and
    of proven real ones (solver_core.certify)."""
    runs = []
    for i in range(instances):
        s = instance_seed(seed, problem, i)
        rng = np.random.default_rng(s)
        res = solve_canonical(problem, random_complex_instance(problem, rng), seed=s,
                              threads=threads, time_limit_s=600, certify=certify)
        run = {"seed": s, "found": res.n_solutions, "status": res.status,
               "failed_paths": res.stats["failed_paths"], "stages": res.stages,
               "singular_near": res.stats.get("singular_near_solutions", 0),
               "max_residual": max((x.residual for x in res.solutions), default=0.0),
               "seconds": res.stats["seconds"]}
        if certify:
            c = res.stats["certificates"]
            run.update(certified=c["distinct"], certified_real=c["real"],
                       genuine_proven=c["genuine_proven"], certify_s=c["seconds"])
        runs.append(run)
    row = {"problem": problem.name, "degree": problem.degree, "runs": runs,
           "match": all(r["found"] == problem.degree for r in runs)}
    if certify:
        row["certified_match"] = all(r["certified"] == problem.degree for r in runs)
    return row


def select(names=None):
    if not names:
        return list(PROBLEMS)
    return [REGISTRY[n] for n in names]


def _e(x):
    """1e-10, 1e10: a power of ten as the report writes it."""
    return f"{x:.0e}".replace("e+", "e")


def theorem6_markdown(rows, seed, witness_version, seconds):
    """results/theorem6.md: the table with seeds, machine, timing, commit and command."""
    prov = provenance()
    m = prov["machine"]
    ok = sum(r["match"] for r in rows)
    n_inst = sum(len(r["runs"]) for r in rows)
    certified = all("certified_match" in r for r in rows) and bool(rows)
    lines = [
        "# Theorem 6 reproduced",
        "",
        f"{ok} of {len(rows)} problems: found == paper degree on every instance "
        f"({n_inst} random complex instances in all).",
        "",
    ]
    if certified:
        cok = sum(r["certified_match"] for r in rows)
        lines += [
            f"Certified (`--certify`, solver_core.certify; README \"Certificates\"): {cok} of "
            f"{len(rows)} problems have paper-degree solutions certified unique zeros "
            "(Krawczyk) with pairwise disjoint enclosures on every instance; 'proven "
            "real' counts the zeros proven real (complex data: none expected); "
            "'genuine proven' the zeros proven to solve every stacked row (problems "
            "without PPP).",
            "",
        ]
    lines += [
        "Method: witness method (4912 paths from the stored witness set "
        f"`{witness_version}`, gamma trick), filters in_L_special → Gauss–Newton "
        f"refinement on all stacked rows → physical → tight (residual ≤ {_e(TIGHT_TOL)} at a "
        f"regular endpoint, condition ≤ {_e(SOLUTION_COND_MAX)}) → distinct. 'Singular "
        f"near-solutions rejected': candidates with a tight residual ≤ {_e(TIGHT_TOL)} at a "
        f"singular endpoint (condition > {_e(SOLUTION_COND_MAX)}; they sit at 1e-13..1e-11 "
        "where true solutions sit at 1e-16..1e-15). Data: complex Gaussian points and lines; "
        f"instance seed = crc32(\"{seed}:<problem>:<i>\"), also the homotopy's seed.",
        "",
        f"Machine: {m['arch']}, {m['cpus']} cores, Python {m['python']}; total "
        f"{seconds:.0f} s wall ({prov['date']}). Commit: `{prov['commit']}`. "
        f"Command: `{prov['command']}`.",
        "",
        "| problem | paper degree | found per instance | match | "
        + ("certified distinct per instance | proven real | genuine proven | "
           "certify s | " if certified else "")
        + "failed paths | in_L_special / physical / tight | max residual | singular "
        "near-solutions rejected | seconds per instance | seeds |",
        "|---|---|---|---|" + ("---|---|---|---|" if certified else "")
        + "---|---|---|---|---|---|",
    ]
    for r in rows:
        found = ", ".join(str(x["found"]) for x in r["runs"])
        failed = ", ".join(str(x["failed_paths"]) for x in r["runs"])
        st = "; ".join(f"{x['stages']['in_L_special']}/{x['stages']['physical']}/"
                       f"{x['stages']['tight']}" for x in r["runs"])
        secs = ", ".join(f"{x['seconds']:.1f}" for x in r["runs"])
        seeds = ", ".join(str(x["seed"]) for x in r["runs"])
        mres = f"{max(x['max_residual'] for x in r['runs']):.1e}"
        near = ", ".join(str(x["singular_near"]) for x in r["runs"])
        cert = ""
        if certified:
            def per(key, fmt="{}", runs=r["runs"]):
                return ", ".join(fmt.format(x[key]) for x in runs)

            mark = "" if r["certified_match"] else " **(< degree)**"
            cert = (f"{per('certified')}{mark} | {per('certified_real')} | "
                    f"{per('genuine_proven')} | {per('certify_s', '{:.2f}')} | ")
        lines.append(f"| {r['problem']} | {r['degree']} | {found} | "
                     f"{'yes' if r['match'] else '**no**'} | {cert}{failed} | {st} | "
                     f"{mres} | {near} | {secs} | {seeds} |")
    return "\n".join(lines) + "\n"
