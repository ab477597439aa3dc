"""The problem registry (Theorem 6), problem names and view relabelling (DESIGN §1)."""

import itertools
import zlib
from collections import Counter

import numpy as np
import pytest

from solver_core.kinds import CODIM
from solver_core.problems import (
    ALL_KINDS,
    KINDS5,
    PROBLEMS,
    REGISTRY,
    Problem,
    ProblemError,
    Relabelling,
    input_problem_name,
    parse_problem_name,
    problem_name,
    relabel,
)

CODIM5 = (3, 2, 2, 2, 1)


def _minimal_weights():
    """Every nonnegative w with 3w1+2w2+2w3+2w4+w5 = 11 and w2 >= w3, by brute force."""
    out = set()
    for w in itertools.product(range(12), repeat=5):
        if sum(c * d for c, d in zip(CODIM5, w, strict=True)) == 11 and w[1] >= w[2]:
            out.add(w)
    return out


# ----------------------------------------------------------------------------------
# The table
# ----------------------------------------------------------------------------------


def test_kind_orders_agree_with_geometry():
    assert KINDS5 == ("PPP", "PPL", "PLP", "LLL", "PLL")  # the weight-vector order
    assert set(ALL_KINDS) == set(CODIM) and len(ALL_KINDS) == 8
    assert tuple(CODIM[k] for k in KINDS5) == CODIM5


def test_66_unique_minimal_problems():
    assert len(PROBLEMS) == 66
    assert len({p.weights for p in PROBLEMS}) == 66
    assert len({p.name for p in PROBLEMS}) == 66
    assert set(REGISTRY) == {p.name for p in PROBLEMS}
    for p in PROBLEMS:
        assert REGISTRY[p.name] is p
        assert len(p.weights) == 5 and all(isinstance(c, int) and c >= 0 for c in p.weights)
        assert sum(c * d for c, d in zip(CODIM5, p.weights, strict=True)) == 11, p.name
        assert p.weights[1] >= p.weights[2], p.name
        assert p.degree > 0 and p.degree % 8 == 0, p.name  # every printed degree is


def test_table_is_exactly_all_minimal_weight_vectors():
    expected = _minimal_weights()
    assert len(expected) == 66
    assert {p.weights for p in PROBLEMS} == expected


def test_table_order_first_and_last_rows():
    assert PROBLEMS[0].weights == (3, 1, 0, 0, 0) and PROBLEMS[0].degree == 272
    assert PROBLEMS[-1].weights == (0, 0, 0, 0, 11) and PROBLEMS[-1].degree == 4912
    # The paper sorts by #PPP descending: a transposed row would break this.
    w1 = [p.weights[0] for p in PROBLEMS]
    assert w1 == sorted(w1, reverse=True)


@pytest.mark.parametrize(
    "weights, degree",
    [
        ((3, 1, 0, 0, 0), 272),
        ((1, 4, 0, 0, 0), 160),
        ((3, 0, 0, 1, 0), 216),
        ((0, 5, 0, 0, 1), 160),
        ((0, 0, 0, 0, 11), 4912),
        ((2, 0, 0, 0, 5), 1072),
        ((0, 0, 0, 1, 9), 3936),
        ((1, 2, 2, 0, 0), 672),
        ((0, 2, 2, 0, 3), 1680),
        ((0, 1, 0, 1, 7), 2808),
    ],
)
def test_spot_degrees(weights, degree):
    p = REGISTRY[problem_name(weights)]
    assert p.weights == weights and p.degree == degree


def test_names_rows_and_kinds():
    p = REGISTRY["1PPP+4PPL"]
    assert p.weights == (1, 4, 0, 0, 0)
    assert p.kinds == ("PPP", "PPL", "PPL", "PPL", "PPL")
    assert p.n_rows == 9 + 4 * 3
    assert REGISTRY["11PLL"].n_rows == 11
    assert problem_name((0, 2, 1, 2, 1)) == "2PPL+1PLP+2LLL+1PLL"
    for p in PROBLEMS:
        assert p.n_rows == 9 * p.weights[0] + 3 * sum(p.weights[1:4]) + p.weights[4]
        assert len(p.kinds) == sum(p.weights)
        assert tuple(Counter(p.kinds)[k] for k in KINDS5) == p.weights
        # Canonical order: the kinds appear sorted by their KINDS5 position.
        assert [KINDS5.index(k) for k in p.kinds] == sorted(KINDS5.index(k) for k in p.kinds)
        assert "0" not in [t[0] for t in p.name.split("+")]
        # The n_rows of Prop. 13 rows is the width of the randomiser.
        assert (
            sum({"PPP": 9, "PPL": 3, "PLP": 3, "LLL": 3, "PLL": 1}[k] for k in p.kinds) == p.n_rows
        )


def test_problem_rejects_bad_weights():
    with pytest.raises(ValueError):
        Problem((1, 2, 3), 5)
    with pytest.raises(ValueError):
        Problem((1, -1, 0, 0, 0), 5)
    assert Problem([1, 4, 0, 0, 0], 160) == REGISTRY["1PPP+4PPL"]


# ----------------------------------------------------------------------------------
# Randomiser
# ----------------------------------------------------------------------------------


def test_randomizer_is_the_documented_fixed_matrix():
    for name in ("1PPP+4PPL", "11PLL", "3PPP+1LLL"):
        p = REGISTRY[name]
        m = p.randomizer()
        assert m.shape == (11, p.n_rows) and m.dtype == np.complex128
        rng = np.random.default_rng(zlib.crc32(("trifocal-randomizer:" + name).encode()))
        re = rng.standard_normal((11, p.n_rows))
        im = rng.standard_normal((11, p.n_rows))
        assert np.array_equal(m, (re + 1j * im) / np.sqrt(2))


def test_randomizer_cached_read_only_and_distinct():
    p = REGISTRY["1PPP+4PPL"]
    m = p.randomizer()
    assert p.randomizer() is m
    assert not m.flags.writeable
    with pytest.raises(ValueError):
        m[0, 0] = 0
    # An equal Problem built elsewhere gets the same matrix.
    assert np.array_equal(Problem((1, 4, 0, 0, 0), 160).randomizer(), m)
    q = REGISTRY["5PPL+1PLL"]
    assert q.n_rows == 16
    assert not np.allclose(q.randomizer()[:, :11], m[:, :11])


def test_randomizer_is_generic():
    m = REGISTRY["4PPL+1LLL+1PLL"].randomizer()
    # Unit complex variance, and full rank 11 (a rank drop would lose equations).
    assert 0.7 < np.mean(np.abs(m) ** 2) < 1.3
    assert np.linalg.matrix_rank(m) == 11


# ----------------------------------------------------------------------------------
# Problem names
# ----------------------------------------------------------------------------------


def test_parse_all_canonical_names():
    for p in PROBLEMS:
        assert parse_problem_name(p.name) is p


@pytest.mark.parametrize(
    "text", ["1PPP+4PPL", " 1PPP + 4PPL ", "1ppp+4Ppl", "4PPL+1PPP", "1PPP +4PPL"]
)
def test_parse_tolerant_forms(text):
    assert parse_problem_name(text) is REGISTRY["1PPP+4PPL"]


@pytest.mark.parametrize(
    "text, words",
    [
        ("1PPP+4XYZ", ["unknown kind", "XYZ"]),
        ("1PPP+2PPL+2PPL", ["repeated kind", "PPL"]),
        ("1PPP+3PPL", ["not minimal", "9", "11"]),
        ("6LLL", ["not minimal", "12"]),
        ("1PPP+4PLP", ["swap views B and C", "1PPP+4PPL"]),
        ("1PPP+1PPL+3PLP", ["swap views B and C", "1PPP+3PPL+1PLP"]),
        ("1PPP+4LPP", ["LPP", "relabel"]),
        ("PPP+4PPL", ["count"]),
        ("", ["empty"]),
        ("1PPP++4PPL", ["bad term"]),
        ("0PPP+5PPL+1PLL", ["zero"]),
    ],
)
def test_parse_errors_say_what_is_wrong(text, words):
    with pytest.raises(ProblemError) as e:
        parse_problem_name(text)
    for w in words:
        assert w in str(e.value)


def test_problem_error_is_value_error():
    assert issubclass(ProblemError, ValueError)


def test_input_problem_name():
    assert input_problem_name(["LPL", "PPP", "LPP", "LPP", "LPP"]) == "1PPP+3LPP+1LPL"
    assert input_problem_name(["LLP", "LPL", "PLL", "LLL", "LPP", "PLP", "PPL", "PPP"]) == (
        "1PPP+1PPL+1PLP+1LPP+1LLL+1PLL+1LPL+1LLP"
    )
    with pytest.raises(ProblemError):
        input_problem_name(["PPX"])


# ----------------------------------------------------------------------------------
# Relabelling
# ----------------------------------------------------------------------------------


def _is_reference(kinds, r):
    return all(k[r] == "P" for k in kinds if k != "LLL")


def test_canonical_problems_map_to_themselves():
    for p in PROBLEMS:
        rl = relabel(p.kinds)
        assert isinstance(rl, Relabelling)
        assert rl.view_order == (0, 1, 2), p.name
        assert rl.canonical_kinds == p.kinds
        assert rl.problem is p
        assert rl.input_problem == p.name


def test_plp_major_input_swaps_b_and_c():
    rl = relabel(["PLP"] * 4 + ["PPP"])
    assert rl.view_order == (0, 2, 1)
    assert rl.problem.name == "1PPP+4PPL"
    assert rl.canonical_kinds == ("PPL",) * 4 + ("PPP",)
    assert rl.input_problem == "1PPP+4PLP"


def test_equal_ppl_plp_keeps_view_order():
    rl = relabel(["PPP", "PPL", "PPL", "PLP", "PLP"])
    assert rl.view_order == (0, 1, 2) and rl.problem.name == "1PPP+2PPL+2PLP"


def test_lpp_problem_uses_view_1_as_reference():
    kinds = ["PPP", "LPP", "LPP", "LPP", "LPP"]
    rl = relabel(kinds)
    assert rl.view_order[0] == 1
    assert rl.problem.name == "1PPP+4PPL"
    assert rl.canonical_kinds == ("PPP", "PPL", "PPL", "PPL", "PPL")
    assert rl.input_problem == "1PPP+4LPP"
    for k, ck in zip(kinds, rl.canonical_kinds, strict=True):
        assert "".join(k[j] for j in rl.view_order) == ck


def test_llp_lpl_problem_uses_view_2():
    kinds = ["LLP"] * 5 + ["PPP", "PPP"]
    rl = relabel(kinds)
    assert rl.view_order[0] == 2
    assert rl.problem.name == "2PPP+5PLL"


def test_no_common_point_view_is_rejected():
    kinds = ["PLL"] * 6 + ["LPL"] * 5
    assert sum(CODIM[k] for k in kinds) == 11
    with pytest.raises(ProblemError, match="no view is a point in every non-LLL"):
        relabel(kinds)
    with pytest.raises(ProblemError, match="no view is a point"):
        relabel(["PPP", "LPP", "PLP", "PLL", "PLL", "PLL", "LPL"])


@pytest.mark.parametrize(
    "kinds, total",
    [
        (["PPP", "PPL", "PPL", "PPL"], 9),
        (["PPP", "PPL", "PPL", "PPL", "PLL"], 10),
        (["PPP", "PPL", "PPL", "PPL", "PPL", "PLL"], 12),
        (["LLL"] * 5, 10),
        (["LLL"] * 6, 12),
        (["PPP"] * 4, 12),
    ],
)
def test_non_minimal_sets_are_rejected_with_the_sum(kinds, total):
    with pytest.raises(ProblemError) as e:
        relabel(kinds)
    msg = str(e.value)
    assert msg.startswith(f"not minimal: the codimensions add up to {total}, not 11")
    for k in set(kinds):
        assert k in msg


def test_all_lll_is_never_minimal():
    for n in range(1, 12):
        with pytest.raises(ProblemError, match="not minimal"):
            relabel(["LLL"] * n)


def test_empty_and_unknown_kinds_are_rejected():
    with pytest.raises(ProblemError):
        relabel([])
    with pytest.raises(ProblemError) as e:
        relabel(["PPP", "PPX", "PPL", "PPL", "PPL"])
    assert "PPX" in str(e.value) and "LLP" in str(e.value)
    with pytest.raises(ProblemError):
        relabel(["ppp", "ppl", "ppl", "ppl", "ppl"])  # case-sensitive at this layer


def _count_vectors(kinds, budget):
    """Every count vector over kinds with sum of count * codim == budget."""
    if not kinds:
        if budget == 0:
            yield ()
        return
    for c in range(budget // CODIM[kinds[0]] + 1):
        for rest in _count_vectors(kinds[1:], budget - c * CODIM[kinds[0]]):
            yield (c,) + rest


def test_every_minimal_eight_kind_set_is_relabelled_or_rejected():
    # Exhaustive over all multisets of the 8 kinds whose codimensions add up to 11.
    n_ok = n_rejected = 0
    for counts in _count_vectors(ALL_KINDS, 11):
        kinds = [k for k, c in zip(ALL_KINDS, counts, strict=True) for _ in range(c)]
        refs = [r for r in range(3) if _is_reference(kinds, r)]
        if not refs:
            with pytest.raises(ProblemError, match="no view"):
                relabel(kinds)
            n_rejected += 1
            continue
        rl = relabel(kinds)
        n_ok += 1
        assert rl.view_order[0] == refs[0]
        assert sorted(rl.view_order) == [0, 1, 2]
        assert rl.problem in PROBLEMS
        assert rl.input_problem == input_problem_name(kinds)
        for k, ck in zip(kinds, rl.canonical_kinds, strict=True):
            assert "".join(k[j] for j in rl.view_order) == ck
    assert n_ok > 66 and n_rejected > 0


def test_relabel_recovers_permuted_canonical_problems(rng):
    for _ in range(200):
        p = PROBLEMS[rng.integers(len(PROBLEMS))]
        orig = list(p.kinds)
        rng.shuffle(orig)
        perm = tuple(int(j) for j in rng.permutation(3))
        # User view j shows canonical view perm[j].
        user = ["".join(k[perm[j]] for j in range(3)) for k in orig]
        rl = relabel(user)
        assert rl.problem is p
        assert Counter(rl.canonical_kinds) == Counter(orig)
        composed = tuple(perm[rl.view_order[k]] for k in range(3))
        for i in range(len(orig)):
            assert rl.canonical_kinds[i] == "".join(orig[i][composed[k]] for k in range(3))
        assert _is_reference(orig, composed[0])
        w = p.weights
        # Only a genuine symmetry of the problem may leave composed off the identity.
        ambiguous = w[1] == w[2] or (w[2] == 0 and w[4] == 0) or (w[1] == 0 and w[4] == 0)
        if not ambiguous:
            assert composed == (0, 1, 2), (p.name, perm, rl.view_order)
