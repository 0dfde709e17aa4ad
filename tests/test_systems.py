"""The two case studies against the paper's equations, and the four back ends against each other."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest

from explorer.errors import ExplorerError
from explorer.systems import SYSTEM_NAMES, get_system
from explorer.systems import interval as I

GEM = {"v": 2.8, "L": 1.75, "dT": 0.1, "dmax": 0.61, "K": 0.45}
AG = {"v": 1.0, "dT": 0.05, "wmax": 0.5, "K": 0.1}


def gem_by_hand(state, percept):
    """Paper Section 3.3: bicycle + Stanley, written out longhand."""
    x, y, th = state
    d, psi = percept
    raw = psi + math.atan(GEM["K"] * d / GEM["v"])
    delta = GEM["dmax"] if raw >= GEM["dmax"] else (max(-GEM["dmax"], raw))
    return (
        x + GEM["v"] * math.cos(th + delta) * GEM["dT"],
        y + GEM["v"] * math.sin(th + delta) * GEM["dT"],
        th + GEM["v"] * math.sin(delta) / GEM["L"] * GEM["dT"],
    ), delta


def agbot_by_hand(state, percept):
    """Paper Section 6: skid-steer + modified Stanley."""
    x, y, th = state
    d, psi = percept
    raw = psi + math.atan(AG["K"] * d / AG["v"])
    lim = AG["wmax"] * AG["dT"]
    omega = AG["wmax"] if raw >= lim else (-AG["wmax"] if raw <= -lim else raw / AG["dT"])
    return (
        x + AG["v"] * math.cos(th) * AG["dT"],
        y + AG["v"] * math.sin(th) * AG["dT"],
        th + omega * AG["dT"],
    ), omega


# (state, percept, expected branch) covering each controller branch
GEM_CASES = [
    ((0.0, 0.5, 0.1), (-0.5, -0.1), "unsaturated"),
    ((1.0, -1.0, -0.2), (3.0, 0.5), "saturated_high"),
    ((2.0, 1.1, 0.25), (-2.0, -0.6), "saturated_low"),
]
AGBOT_CASES = [
    ((0.0, 0.01, 0.01), (-0.01, -0.01), "unsaturated"),
    ((0.5, -0.1, -0.3), (0.1, 0.3), "saturated_high"),
    ((0.0, 0.2, 0.4), (-0.2, -0.4), "saturated_low"),
]


@pytest.mark.parametrize("state,percept,branch", GEM_CASES)
def test_gem_step_matches_paper(state, percept, branch):
    gem = get_system("gem")
    expected, delta = gem_by_hand(state, percept)
    assert gem.branch_of(percept) == branch
    assert gem.control_values(percept) == pytest.approx(delta, abs=1e-15)
    np.testing.assert_allclose(gem.step(state, percept), expected, rtol=0, atol=1e-14)


@pytest.mark.parametrize("state,percept,branch", AGBOT_CASES)
def test_agbot_step_matches_paper(state, percept, branch):
    agbot = get_system("agbot")
    expected, omega = agbot_by_hand(state, percept)
    assert agbot.branch_of(percept) == branch
    assert agbot.control_values(percept) == pytest.approx(omega, abs=1e-14)
    np.testing.assert_allclose(agbot.step(state, percept), expected, rtol=0, atol=1e-14)


def test_saturation_boundary_belongs_to_saturated_branch():
    gem = get_system("gem")
    # psi = delta_max exactly with d = 0: the paper's C takes the ">=" branch.
    assert gem.branch_of([0.0, 0.61]) == "saturated_high"
    assert gem.branch_of([0.0, -0.61]) == "saturated_low"
    assert gem.branch_of([0.0, 0.6099999]) == "unsaturated"


def test_ground_truth_tracking_errors_and_unsafe_sets():
    gem, agbot = get_system("gem"), get_system("agbot")
    np.testing.assert_array_equal(gem.ground_truth([3.0, 0.4, -0.1]), [-0.4, 0.1])
    z = np.array([[-0.4, 0.1], [1.0, -2.0]])
    np.testing.assert_allclose(
        gem.tracking_error("V1", z), np.abs(z[:, 1] + np.arctan(0.45 * z[:, 0] / 2.8)), atol=1e-15
    )
    np.testing.assert_allclose(gem.tracking_error("V2", z), np.abs(z[:, 0]))
    np.testing.assert_allclose(gem.tracking_error("V3", z), np.hypot(z[:, 0], z[:, 1]), atol=1e-15)
    np.testing.assert_allclose(
        agbot.tracking_error("V1", z), np.abs(z[:, 1] + np.arctan(0.1 * z[:, 0] / 1.0)), atol=1e-15
    )
    states = np.array([[0, 1.99, 0.5], [0, 2.01, 0], [0, -2.01, 0], [0, 0, 3.0]])
    np.testing.assert_array_equal(gem.is_unsafe(states), [False, True, True, False])
    states = np.array([[0, 0.2, 0.5], [0, 0.23, 0], [0, 0, 0.53], [0, 0, -0.53], [0, 0.1, 0.1]])
    np.testing.assert_array_equal(agbot.is_unsafe(states), [False, True, True, True, False])


def test_invariant_is_v_next_not_above_v_now():
    gem = get_system("gem")
    state, percept = (0.0, 0.5, 0.1), (-0.5, -0.1)
    nxt, _ = gem_by_hand(state, percept)
    for name, v in {
        "V1": lambda d, p: abs(p + math.atan(0.45 * d / 2.8)),
        "V2": lambda d, p: abs(d),
        "V3": lambda d, p: math.hypot(d, p),
    }.items():
        expected = v(-state[1], -state[2]) - v(-nxt[1], -nxt[2])
        assert gem.invariant_margin(name, state, percept) == pytest.approx(expected, abs=1e-14)
    # Perfect perception keeps V1 non-increasing for a state far from the equilibrium.
    assert gem.invariant_holds("V1", state, gem.ground_truth(state))


def test_domains_and_partitions_from_the_paper():
    gem, agbot = get_system("gem"), get_system("agbot")
    assert gem.domain == {"y": (-1.2, 1.2), "theta": (-math.pi / 12, math.pi / 12)}
    assert agbot.domain == {"y": (-0.228, 0.228), "theta": (-math.pi / 6, math.pi / 6)}
    assert gem.partitions == ("8x5", "8x10", "8x20")
    assert agbot.partitions == ("5x5", "10x10", "20x20")
    assert set(gem.tracking_errors) == {"V1", "V2", "V3"}


# ---------------------------------------------------------------- back ends agree
def random_pairs(system, n, seed):
    rng = np.random.default_rng(seed)
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    states = np.column_stack([
        rng.uniform(-5, 5, n), rng.uniform(1.5 * ylo, 1.5 * yhi, n), rng.uniform(1.5 * tlo, 1.5 * thi, n)
    ])
    # Percepts near the truth and far from it, so every controller branch is exercised.
    percepts = system.ground_truth(states) + rng.normal(0, [0.5 * yhi, 0.5 * thi], (n, 2))
    percepts[: n // 4] = rng.uniform([-3 * yhi, -3 * thi], [3 * yhi, 3 * thi], (n // 4, 2))
    return states, percepts


@pytest.mark.parametrize("name", SYSTEM_NAMES)
def test_numpy_and_pyomo_agree(name):
    import pyomo.environ as pyo

    system = get_system(name)
    states, percepts = random_pairs(system, 10_000, seed=1)
    branches = system.branch_of(percepts)
    assert set(branches) == set(system.branches)
    m = pyo.ConcreteModel()
    names = ("x", "y", "theta", "d", "psi")
    for n in names:
        setattr(m, n, pyo.Param(mutable=True, initialize=0.0))
    env = {n: getattr(m, n) for n in names}
    from explorer.systems.pyomo_backend import to_pyomo

    per_branch = {}
    for branch in system.branches:
        exprs = [to_pyomo(e, env, branch)[0] for e in system.next_state_expressions().values()]
        for v in system.tracking_errors:
            s_now, s_next, guards = system.pyomo_invariant(v, env, branch)
            exprs += [s_now, s_next]
        per_branch[branch] = (exprs, guards)
    numpy_next = system.step(states, percepts)
    numpy_v = {
        v: (system.tracking_error(v, system.ground_truth(states)),
            system.tracking_error(v, system.ground_truth(numpy_next)))
        for v in system.tracking_errors
    }
    for k in range(len(states)):
        for n, value in zip(names, (*states[k], *percepts[k])):
            getattr(m, n).set_value(float(value))
        exprs, guards = per_branch[branches[k]]
        values = [pyo.value(e) for e in exprs]
        assert np.max(np.abs(np.array(values[:3]) - numpy_next[k])) <= 1e-12
        for i, v in enumerate(system.tracking_errors):
            now, nxt = numpy_v[v]
            assert abs(math.sqrt(values[3 + 2 * i]) - now[k]) <= 1e-12
            assert abs(math.sqrt(values[4 + 2 * i]) - nxt[k]) <= 1e-12
        for guard in guards:
            g = pyo.value(guard.expression)
            assert guard.lower is None or g >= guard.lower
            assert guard.upper is None or g <= guard.upper


DRIVER = r"""
void batch(int n, const double *states, const double *percepts, double *out) {
    for (int k = 0; k < n; ++k) {
        const double *s = states + 3 * k, *z = percepts + 2 * k;
        double *o = out + 10 * k, nxt[3], now_z[2], nxt_z[2];
        PREFIX_step(s, z, nxt);
        PREFIX_ground_truth(s, now_z);
        PREFIX_ground_truth(nxt, nxt_z);
        o[0] = nxt[0]; o[1] = nxt[1]; o[2] = nxt[2];
        o[3] = PREFIX_controller(z[0], z[1]);
        o[4] = PREFIX_V1(now_z[0], now_z[1]); o[5] = PREFIX_V1(nxt_z[0], nxt_z[1]);
        o[6] = PREFIX_V2(now_z[0], now_z[1]); o[7] = PREFIX_V2(nxt_z[0], nxt_z[1]);
        o[8] = PREFIX_V3(now_z[0], now_z[1]); o[9] = PREFIX_V3(nxt_z[0], nxt_z[1]);
    }
}
"""


@pytest.mark.parametrize("name", SYSTEM_NAMES)
def test_numpy_and_generated_c_agree(name, tmp_path):
    compiler = shutil.which("gcc") or shutil.which("cc")
    assert compiler, "gcc is installed by scripts/setup.sh"
    system = get_system(name)
    source = tmp_path / f"{name}.c"
    source.write_text(system.c_source() + DRIVER.replace("PREFIX", name))
    library = tmp_path / f"lib{name}.so"
    subprocess.run(
        [compiler, "-O0", "-fPIC", "-shared", "-o", str(library), str(source), "-lm"],
        check=True, capture_output=True,
    )
    lib = ctypes.CDLL(str(library))
    states, percepts = random_pairs(system, 10_000, seed=2)
    out = np.zeros((len(states), 10))
    pointer = ctypes.POINTER(ctypes.c_double)
    lib.batch(
        ctypes.c_int(len(states)),
        np.ascontiguousarray(states).ctypes.data_as(pointer),
        np.ascontiguousarray(percepts).ctypes.data_as(pointer),
        out.ctypes.data_as(pointer),
    )
    nxt = system.step(states, percepts)
    np.testing.assert_allclose(out[:, :3], nxt, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[:, 3], system.control_values(percepts), rtol=0, atol=1e-12)
    for i, v in enumerate(("V1", "V2", "V3")):
        np.testing.assert_allclose(
            out[:, 4 + 2 * i], system.tracking_error(v, system.ground_truth(states)), atol=1e-12
        )
        np.testing.assert_allclose(
            out[:, 5 + 2 * i], system.tracking_error(v, system.ground_truth(nxt)), atol=1e-12
        )


def test_c_source_follows_the_papers_listing():
    source = get_system("gem").c_source()
    assert "atan2(t0, 2.8)" in source
    assert "if (t2 >= 0.61)" in source and "else if (t2 <= -0.61)" in source
    renamed = get_system("gem").c_source(math={"atan2": "my_atan2", "sin": "my_sin"})
    assert "my_atan2(" in renamed and "my_sin(" in renamed and " atan2(" not in renamed


@pytest.mark.parametrize("name", SYSTEM_NAMES)
def test_interval_enclosures_contain_numpy_values(name):
    system = get_system(name)
    rng = np.random.default_rng(3)
    centres_x, centres_z = random_pairs(system, 2_000, seed=4)
    # Boxes from points down to wide ones, so saturation boundaries are straddled.
    widths = rng.choice([0.0, 1e-6, 1e-3, 0.05, 0.3], size=(2_000, 5)) * rng.uniform(0, 1, (2_000, 5))
    lo = np.column_stack([centres_x, centres_z]) - widths
    hi = np.column_stack([centres_x, centres_z]) + widths
    names = ("x", "y", "theta", "d", "psi")
    boxes = {n: (lo[:, i], hi[:, i]) for i, n in enumerate(names)}
    enclosures = {v: system.enclose_invariant(v, boxes) for v in system.tracking_errors}
    from explorer.systems.interval import enclose

    next_boxes = {s: enclose(e, boxes) for s, e in system.next_state_expressions().items()}
    for _ in range(5):
        t = rng.uniform(0, 1, lo.shape)
        t[: len(t) // 10] = rng.integers(0, 2, (len(t) // 10, 5))  # corners too
        points = np.clip(lo + t * (hi - lo), lo, hi)  # rounding could step outside
        states, percepts = points[:, :3], points[:, 3:]
        nxt = system.step(states, percepts)
        for i, s in enumerate(("x", "y", "theta")):
            assert np.all(next_boxes[s][0] <= nxt[:, i]) and np.all(nxt[:, i] <= next_boxes[s][1])
        for v, box in enclosures.items():
            now = system.tracking_error(v, system.ground_truth(states))
            later = system.tracking_error(v, system.ground_truth(nxt))
            for key, value in (("now", now), ("next", later), ("increase", later - now)):
                enclosure_lo, enclosure_hi = box[key]
                assert np.all(enclosure_lo <= value), (v, key)
                assert np.all(value <= enclosure_hi), (v, key)


NAMES = ("x", "y", "theta", "d", "psi")


def _node_types():
    """Every concrete node type of the expression language."""
    from explorer.systems import expr as E

    return {E.Const, E.Var, E.Add, E.Sub, E.Mul, E.Div, E.Atan2, E.Neg, E.Square, E.Sqrt,
            E.Abs, E.Sin, E.Cos, E.Saturate}


def test_every_back_end_table_covers_every_node_type():
    from explorer.systems import derivative_backend, mpmath_backend
    from explorer.systems import expr as E

    concrete = {t for t in vars(E).values() if isinstance(t, type) and issubclass(t, E.Expr)
                and t is not E.Expr and not t.__name__.startswith("_")}
    assert concrete == _node_types()
    assert set(mpmath_backend.HANDLERS) | {E.Var} == concrete
    # Const, Var and Saturate need the walk's context (variables, boxes, clipping)
    assert set(derivative_backend.RULES) | {E.Const, E.Var, E.Saturate} == concrete


@pytest.mark.parametrize("name", SYSTEM_NAMES)
def test_numpy_and_mpmath_agree(name):
    """The exact back end (CBMC replays) against numpy and, for the next state, against the
    paper's equations written out by hand."""
    from explorer.systems import mpmath_backend

    system = get_system(name)
    by_hand = {"gem": gem_by_hand, "agbot": agbot_by_hand}[name]
    states, percepts = random_pairs(system, 300, seed=6)
    numpy_next = system.step(states, percepts)
    expressions = system.next_state_expressions()
    for k in range(len(states)):
        env = dict(zip(NAMES, (*states[k], *percepts[k])))
        exact = [float(mpmath_backend.evaluate(expressions[s], env)) for s in NAMES[:3]]
        assert np.max(np.abs(np.array(exact) - numpy_next[k])) <= 1e-12
        assert np.max(np.abs(np.array(exact) - by_hand(states[k], percepts[k])[0])) <= 1e-12
        for v in system.tracking_errors:
            margin = float(system.invariant_margin(v, states[k], percepts[k]))
            now_e, next_e = system.invariant_expressions(v)
            exact_margin = mpmath_backend.evaluate(now_e, env) - mpmath_backend.evaluate(
                next_e, env)
            assert abs(float(exact_margin) - margin) <= 1e-12, (v, k)


def test_mpmath_back_end_is_exact_and_clear_about_missing_variables():
    import mpmath

    from explorer.systems import expr as E
    from explorer.systems import mpmath_backend

    # 1 - cos(x) at x = 1e-9 cancels in double; 60 digits keep it
    tiny = mpmath_backend.evaluate(1.0 - E.cos(E.Var("x")), {"x": 1e-9})
    assert abs(tiny - mpmath.mpf(1e-9) ** 2 / 2) < mpmath.mpf(10) ** -30
    with pytest.raises(KeyError, match="'y'"):
        mpmath_backend.evaluate(E.Var("x") + E.Var("y"), {"x": 1.0})


@pytest.mark.parametrize("name", SYSTEM_NAMES)
def test_derivative_enclosures_contain_the_exact_gradient(name):
    """At points (degenerate boxes) the derivative back end's gradient enclosures of the
    next state and of each V(next) hold the derivatives of the exact function (mpmath)."""
    import mpmath

    from explorer.systems import derivative_backend, mpmath_backend

    system = get_system(name)
    states, percepts = random_pairs(system, 30, seed=7)
    expressions = {**system.next_state_expressions(),
                   **{v: system.invariant_expressions(v)[1] for v in system.tracking_errors}}
    for v, next_e in expressions.items():
        for k in range(len(states)):
            point = dict(zip(NAMES, (*states[k], *percepts[k])))
            boxes = {n: (np.array([x]), np.array([x])) for n, x in point.items()}
            (lo, hi), grad = derivative_backend.enclose_with_gradient(next_e, boxes, NAMES)
            value = mpmath_backend.evaluate(next_e, point)
            assert lo[0] <= value <= hi[0], (v, k)
            for n, g in zip(NAMES, grad):
                def along(t, e=next_e, at=point, n=n):
                    # more digits than diff's own working precision
                    return mpmath_backend.evaluate(e, {**at, n: t}, digits=200)

                with mpmath.workdps(60):
                    exact = mpmath.diff(along, mpmath.mpf(point[n]))
                if g is None:
                    assert abs(exact) < 1e-30, (v, k, n)
                else:
                    slack = 1e-20 * (1 + abs(float(exact)))  # mpmath.diff's step error
                    assert g[0][0] - slack <= exact <= g[1][0] + slack, (v, k, n)


@pytest.mark.parametrize("name", SYSTEM_NAMES)
def test_mean_value_enclosures_contain_numpy_values(name):
    """The mean-value form (derivative back end meet intervals) on boxes holds numpy's
    values, and is no wider than the natural extension."""
    from explorer.systems import derivative_backend
    from explorer.systems.interval import enclose

    system = get_system(name)
    rng = np.random.default_rng(8)
    centres_x, centres_z = random_pairs(system, 500, seed=9)
    widths = rng.choice([0.0, 1e-4, 1e-2], size=(500, 5)) * rng.uniform(0, 1, (500, 5))
    centre = np.column_stack([centres_x, centres_z])
    lo, hi = centre - widths, centre + widths
    lows = {n: lo[:, i] for i, n in enumerate(NAMES)}
    highs = {n: hi[:, i] for i, n in enumerate(NAMES)}
    for v in system.tracking_errors:
        _, next_e = system.invariant_expressions(v)
        if not derivative_backend.saturations_continuous(next_e):
            continue
        (mlo, mhi), _ = derivative_backend.mean_value_enclosure(next_e, lows, highs)
        nlo, nhi = enclose(next_e, {n: (lows[n], highs[n]) for n in NAMES})
        assert np.all(mlo >= nlo) and np.all(mhi <= nhi)
        for _ in range(3):
            t = rng.uniform(0, 1, lo.shape)
            points = np.clip(lo + t * (hi - lo), lo, hi)
            nxt = system.step(points[:, :3], points[:, 3:])
            values = system.tracking_error(v, system.ground_truth(nxt))
            assert np.all(mlo <= values) and np.all(values <= mhi), v


def test_interval_kernels_are_sound_on_samples():
    rng = np.random.default_rng(5)
    a = np.sort(rng.uniform(-10, 10, (2, 5000)), axis=0)
    b = np.sort(rng.uniform(-10, 10, (2, 5000)), axis=0)
    t = rng.uniform(0, 1, (2, 5000))
    xa, xb = a[0] + t[0] * (a[1] - a[0]), b[0] + t[1] * (b[1] - b[0])
    for fn, value in (
        (I.add, xa + xb), (I.sub, xa - xb), (I.mul, xa * xb), (I.div, xa / xb),
    ):
        lo, hi = fn(a[0], a[1], b[0], b[1])
        assert np.all((lo <= value) & (value <= hi)), fn.__name__
    for fn, value in ((I.sin, np.sin(xa)), (I.cos, np.cos(xa)), (I.square, xa * xa),
                      (I.fabs, np.abs(xa))):
        lo, hi = fn(a[0], a[1])
        assert np.all((lo <= value) & (value <= hi)), fn.__name__
    lo, hi = I.atan2(a[0], a[1], np.full(5000, 2.8), np.full(5000, 2.8))
    assert np.all((lo <= np.arctan2(xa, 2.8)) & (np.arctan2(xa, 2.8) <= hi))
    # The enclosures are not trivially wide.
    lo, hi = I.sin(np.array([0.1]), np.array([0.2]))
    assert hi - lo < 0.11 and lo > 0.09


# ---------------------------------------------------------------- bad input
def test_unknown_system_is_a_clear_error():
    with pytest.raises(ExplorerError, match="unknown system 'car'.*gem, agbot"):
        get_system("car")


def test_wrong_shapes_and_nan_are_clear_errors():
    gem = get_system("gem")
    with pytest.raises(ValueError, match=r"states must have shape \(N, 3\)"):
        gem.step(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"percepts must have shape \(N, 2\)"):
        gem.step(np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        gem.step([0.0, np.nan, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="differ in length"):
        gem.step(np.zeros((4, 3)), np.zeros((3, 2)))
    with pytest.raises(ExplorerError, match="unknown invariant 'V9'"):
        gem.tracking_error("V9", [0.0, 0.0])
    with pytest.raises(ValueError, match="numeric"):
        gem.ground_truth([["a", "b", "c"]])
