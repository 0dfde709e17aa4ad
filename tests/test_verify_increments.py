"""The increment check of the invariant (``explorer.verify._increments``): its C lines,
run here in exact rational arithmetic with the fixed-point grid's rounding, bound the exact
V(m*(now)) and V(m*(next)) - V(m*(now)) as they claim, for every rounding direction of the
products; and V's that the rules do not cover keep the rounded comparison."""

from __future__ import annotations

import re
from fractions import Fraction

import mpmath
import numpy as np
import pytest

from explorer.systems import expr as E
from explorer.systems import get_system, mpmath_backend
from explorer.verify import _increments
from explorer.verify._harness import HarnessOptions, build_harness

Q = Fraction(1, 2**24)
_LITERAL = re.compile(r"\(\(explorer_real\)(-?0x[0-9a-f.]+p[+-]?\d+)\)")
_LINE = re.compile(r"^\s*explorer_real (inc_\w+) = (.*?);(?: /\*.*\*/)?$")
_PERTURB = re.compile(r"explorer_perturb\((inc_\w+), (L\('[^']+'\))\)")
_RANGE = re.compile(r'__CPROVER_assert\((.*), "encoding: ')


class Fixed:
    """A grid value; + and - exact, * rounded to the grid by ``Fixed.mode``."""

    mode = "nearest"

    def __init__(self, value: Fraction) -> None:
        assert (value / Q).denominator == 1, "off the grid"
        self.value = value

    def __add__(self, other: Fixed) -> Fixed:
        return Fixed(self.value + other.value)

    def __sub__(self, other: Fixed) -> Fixed:
        return Fixed(self.value - other.value)

    def __neg__(self) -> Fixed:
        return Fixed(-self.value)

    def __abs__(self) -> Fixed:
        return Fixed(abs(self.value))

    def __le__(self, other: Fixed) -> bool:
        return self.value <= other.value

    def __ge__(self, other: Fixed) -> bool:
        return self.value >= other.value

    def __mul__(self, other: Fixed) -> Fixed:
        exact = self.value * other.value / Q
        rounded = {"nearest": round(exact), "down": exact.__floor__(), "up": exact.__ceil__()}
        return Fixed(Fraction(rounded[Fixed.mode]) * Q)


def L(text: str) -> Fixed:  # reads like the C literal it replaces
    return Fixed(Fraction(float.fromhex(text)))


def _mp(value: Fraction) -> mpmath.mpf:
    return mpmath.mpf(value.numerator) / value.denominator


def _grid(value: float) -> Fixed:
    return Fixed(Fraction(round(Fraction(value) / Q)) * Q)


def _program(source: str):
    """The check's lines: (assignments as Python, the bounded value and increment)."""
    start = source.index("by increments (explorer.verify._increments)")
    body = source[start:source.index("__CPROVER_assert(explorer_fabs(inc_s", start)
                  if "inc_s" in source else source.index('__CPROVER_assert(inc_k', start)]
    body = _LITERAL.sub(lambda m: f"L('{m.group(1)}')", body).replace("explorer_fabs", "abs")
    steps, bounds = [], {}
    for line in body.splitlines():
        perturbed = _PERTURB.search(line)
        if perturbed:
            name = line.split("=")[0].split()[-1]
            bounds[name] = (perturbed.group(1), perturbed.group(2))
            continue
        match, in_range = _LINE.match(line), _RANGE.search(line)
        if match:
            steps.append((match.group(1), match.group(2)))
        elif in_range:  # the encoding's range, asserted (CBMC proves it): checked as a step
            steps.append(("in_range", in_range.group(1).replace("&&", "and")))
    return steps, bounds


def _run(steps, truth, next_truth) -> dict[str, Fixed]:
    env = {"L": L, "truth": truth, "next_truth": next_truth, "abs": abs}
    for name, expression in steps:
        env[name] = eval(expression, env)  # our own generated arithmetic, nothing else
        if name == "in_range" and not env[name]:
            return None  # CBMC would report the range assertion: no bound is claimed
    return env


CASES = [
    # system, invariant, cell bounds, radius
    ("gem", "V1", {"y": [-0.6, -0.3], "theta": [0.157, 0.262]}, 0.03),
    ("gem", "V1", {"y": [-1.2, -0.9], "theta": [-0.26, -0.21]}, 0.1),
    ("gem", "V3", {"y": [0.3, 0.6], "theta": [-0.1, 0.0]}, 0.05),
    ("agbot", "V1", {"y": [-0.1, -0.05], "theta": [0.05, 0.15]}, 0.02),
]


@pytest.mark.parametrize("system_name, invariant, bounds, radius", CASES)
@pytest.mark.parametrize("mode", ["nearest", "down", "up"])
def test_increments_bound_the_exact_tracking_error(system_name, invariant, bounds, radius,
                                                   mode):
    system = get_system(system_name)
    harness = build_harness(system, invariant=invariant, norm="l2", bounds=bounds,
                            A=np.eye(2), b=np.zeros(2), radius=radius)
    assert harness.comparison == "increment"
    steps, bounds_c = _program(harness.source)
    root = system.tracking_errors[invariant].expression
    inner = root.a  # V1 = |s|: s is bounded; V3 = sqrt(a): its radicand
    value_name, value_bound = bounds_c.get("inc_s", (None, None))
    inc_name, inc_bound = bounds_c["inc_k"]
    rng = np.random.default_rng(7)
    Fixed.mode = mode
    worst = [0.0, 0.0]
    checked = 0
    for _ in range(300):
        y = rng.uniform(*bounds["y"])
        theta = rng.uniform(*bounds["theta"])
        truth = [_grid(-y), _grid(-theta)]
        # any fixed-point next state the program might reach: one step with a nearby percept
        percept = np.array([-y, -theta]) + rng.uniform(-radius, radius, 2)
        nxt = system.step(np.array([0.0, y, theta]), percept)
        next_truth = [_grid(-nxt[1]), _grid(-nxt[2])]
        env = _run(steps, truth, next_truth)
        if env is None:
            continue
        checked += 1
        with mpmath.workdps(50):
            now = mpmath_backend.evaluate(inner, {"d": float(truth[0].value),
                                                  "psi": float(truth[1].value)})
            later = mpmath_backend.evaluate(inner, {"d": float(next_truth[0].value),
                                                    "psi": float(next_truth[1].value)})
            increment_error = abs(_mp(env[inc_name].value) - (later - now))
            assert increment_error <= _mp(eval(inc_bound, {"L": L}).value)
            worst[1] = max(worst[1], float(increment_error))
            if value_name:
                value_error = abs(_mp(env[value_name].value) - now)
                assert value_error <= _mp(eval(value_bound, {"L": L}).value)
                worst[0] = max(worst[0], float(value_error))
    assert checked >= 250 and worst[1] > 0


def test_increment_check_is_the_default_and_rounded_keeps_the_old_comparison():
    system = get_system("gem")
    kw = {"invariant": "V1", "norm": "l2", "bounds": {"y": [-0.6, -0.3], "theta": [0.1, 0.2]},
          "A": np.eye(2), "b": np.zeros(2), "radius": 0.03}
    new = build_harness(system, **kw)
    old = build_harness(system, options=HarnessOptions(comparison="rounded", ball="wide"), **kw)
    assert "inc_k" in new.source and "gem_V1(next_truth[0], next_truth[1]) <=" not in new.source
    assert "gem_V1(next_truth[0], next_truth[1]) <= gem_V1(truth[0], truth[1])" in old.source
    assert "explorer_wide" not in new.source.split("int main")[0].split("explorer_perceive")[1]
    assert "exact tracking error" in new.encoding_summary()["claim"]
    assert "exact tracking error" not in old.encoding_summary()["claim"]
    assert new.properties == old.properties  # the same two system properties


def test_a_tracking_error_outside_the_rules_keeps_the_rounded_comparison():
    d, psi = E.Var("d"), E.Var("psi")
    system = get_system("gem")
    assert all(_increments.supported(system, name) for name in ("V1", "V2", "V3"))
    assert _increments.supported_expression(E.fabs(E.sin(d) * psi + E.square(d - 0.5)))
    for outside in (E.fabs(d / (psi + 3.0)), E.fabs(E.sqrt(E.square(d) + 1.0) + psi),
                    E.fabs(E.atan2(d, psi + 3.0)), E.fabs(E.Var("y")),
                    E.fabs(psi * (E.Const(2.0) + E.Const(1.0)))):
        assert not _increments.supported_expression(outside)


@pytest.mark.parametrize("radius", [5.23e-4, 0.0261, 0.259, 0.9])
@pytest.mark.parametrize("mode", ["nearest", "down", "up"])
def test_narrow_ball_admits_the_exact_ball_and_little_more(radius, mode):
    """The narrow ball (explorer_real squares of the scaled differences) passes every grid
    percept of the exact ball, and none farther than r (1 + 10q) from the centre."""
    from explorer.verify._harness import _Literals, ball_condition, narrow_scale

    lit = _Literals(HarnessOptions())
    scale = narrow_scale("l2", radius, lit)
    assert scale is not None and 0.5 < radius * scale <= 1
    condition = ball_condition("l2", "e0", "e1", radius, lit, ("s0", "s1"))
    assert "explorer_wide" not in condition
    text = _LITERAL.sub(lambda m: f"L('{m.group(1)}')", condition.split("/*")[0])
    text = text.replace("explorer_fabs", "abs").replace("&&", "and")
    factor = L(lit(scale)[len("((explorer_real)"):-1])
    Fixed.mode = mode
    rng = np.random.default_rng(3)
    limit = Fraction(radius) * (1 + 10 * Q)
    inside = outside = 0
    for _ in range(400):
        angle = rng.uniform(0, 2 * np.pi)
        rho = radius * (1 + rng.uniform(-3e-6, 3e-6))  # grid points around the circle
        e0, e1 = _grid(rho * np.cos(angle)), _grid(rho * np.sin(angle))
        distance2 = e0.value**2 + e1.value**2
        passes = eval(text, {"L": L, "abs": abs, "e0": e0, "e1": e1,
                             "s0": e0 * factor, "s1": e1 * factor})
        if distance2 <= Fraction(radius) ** 2:
            assert passes, (float(e0.value), float(e1.value))
            inside += 1
        elif distance2 > limit**2:
            assert not passes, (float(e0.value), float(e1.value))
            outside += 1
    assert inside > 50 and outside > 50


@pytest.mark.cbmc
@pytest.mark.parametrize("radius, d, psi, centre_d, centre_psi, ratio", [
    # GEM 8x5 cell 2,4: S = 32, admitted while (e S) * (e S) was inline (S**2 folded, 0)
    (0.026123276557507864, "0x1.38c69e0000000p-1", "-0x1.0e23400000000p-3",
     "0x1.3059a60000000p-1", "-0x1.411f400000000p-3", 1.14),
    # GEM 8x20 cell 1,17: S = 1024, admitted while S was one literal (over 128: cast to 0)
    (0.000523311222989681, "0x1.c6fff80000000p-1", "-0x1.7392880000000p-3",
     "0x1.c6d9b40000000p-1", "-0x1.749df80000000p-3", 1.12),
])
def test_cbmc_keeps_a_percept_outside_the_narrow_ball_out(tmp_path, radius, d, psi, centre_d,
                                                          centre_psi, ratio):
    """Counterexamples of earlier versions of the narrow ball: percepts outside the ball
    that CBMC admitted. The harness's own ball, with the percept and centre pinned to them,
    must now exclude them."""
    import subprocess

    from explorer import tools
    from explorer.verify._cbmc import C_DIR

    try:
        cbmc = tools.cbmc_path()
    except Exception as error:  # noqa: BLE001 (a missing CBMC skips, as elsewhere)
        pytest.skip(f"CBMC not installed: {error}")
    distance = np.hypot(float.fromhex(d) - float.fromhex(centre_d),
                        float.fromhex(psi) - float.fromhex(centre_psi))
    assert distance == pytest.approx(ratio * radius, rel=0.01)
    system = get_system("gem")
    harness = build_harness(
        system, invariant="V1", norm="l2", bounds={"y": [-0.6, -0.3], "theta": [0.157, 0.262]},
        A=np.eye(2), b=np.zeros(2), radius=radius)
    source = harness.source
    ball = source[source.index("    explorer_real ball_d"):source.index("    z.d = d;")]
    assert "ball_d * ball_d" in ball
    literals = [abs(float.fromhex(m.group(1))) for m in _LITERAL.finditer(ball)]
    assert max(literals) < 128  # every literal fits fixedbv[32][24]
    pinned = source[:source.index("int main(void) {")] + f"""int main(void) {{
    explorer_real d = nondet_explorer_real(), psi = nondet_explorer_real();
    __CPROVER_assume(d == ((explorer_real){d}));
    __CPROVER_assume(psi == ((explorer_real){psi}));
    explorer_real centre_d = ((explorer_real){centre_d});
    explorer_real centre_psi = ((explorer_real){centre_psi});
""" + ball + """    __CPROVER_assert(0, "the percept outside the ball passes it");
    return 0;
}
"""
    path = tmp_path / "pinned.c"
    path.write_text(pinned)
    done = subprocess.run([str(cbmc), "-I", str(C_DIR), str(path), "--no-standard-checks"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert "VERIFICATION SUCCESSFUL" in done.stdout, done.stdout[-2000:]
