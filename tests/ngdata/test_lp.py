import numpy as np
import pytest
from scipy.optimize import linprog

from ngdata.lp import solve_lp


def _random_program(rng, feasible: bool):
    n, m_eq, m_ub = 30, 5, 8
    A_eq = rng.normal(size=(m_eq, n))
    A_ub = rng.normal(size=(m_ub, n))
    x0 = rng.uniform(0.1, 1.0, n)  # a feasible point inside the box [0, 2]
    b_eq = A_eq @ x0
    b_ub = A_ub @ x0 + rng.uniform(0, 0.5, m_ub)
    if not feasible:  # x >= 0 and sum x <= -1 cannot both hold
        A_ub = np.vstack([A_ub, np.ones(n)])
        b_ub = np.r_[b_ub, -1.0]
    return rng.normal(size=n), A_eq, b_eq, A_ub, b_ub


@pytest.mark.parametrize("feasible", [True, False])
def test_solve_lp_agrees_with_scipy(feasible):
    rng = np.random.default_rng(3)
    for _ in range(20):
        c, A_eq, b_eq, A_ub, b_ub = _random_program(rng, feasible)
        ref = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=(0, 2), method="highs")
        got = solve_lp(c, A_eq=A_eq, b_eq=b_eq, A_ub=A_ub, b_ub=b_ub, lower=0.0, upper=2.0)
        assert got.optimal == (ref.status == 0) == feasible
        if feasible:
            assert got.fun == pytest.approx(ref.fun, abs=1e-7)
            assert np.allclose(A_eq @ got.x, b_eq, atol=1e-7)
            assert (A_ub @ got.x <= b_ub + 1e-7).all() and (got.x >= -1e-9).all() and (got.x <= 2 + 1e-9).all()


def test_solve_lp_unbounded_and_per_column_bounds():
    # minimise -x0 with x0 unbounded above: no optimum
    assert not solve_lp([-1.0, 0.0], A_ub=[[0.0, 1.0]], b_ub=[1.0]).optimal
    # per-column bounds: x0 in [0, inf), x1 in [0, 1]; maximise x0 + x1 with x0 <= 3
    res = solve_lp([-1.0, -1.0], A_ub=[[1.0, 0.0]], b_ub=[3.0], upper=[np.inf, 1.0])
    assert res.optimal and res.x == pytest.approx([3.0, 1.0]) and res.fun == pytest.approx(-4.0)
