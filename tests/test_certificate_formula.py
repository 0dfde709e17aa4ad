"""A certificate's V for people (explorer.abstraction.synthesis.readable): the formula shown
evaluates to the certificate's expression, for every template."""

from __future__ import annotations

import re

import numpy as np
import pytest

from explorer.abstraction.synthesis import builtin_template, readable_formula
from explorer.abstraction.synthesis.expression_template import expression_template
from explorer.abstraction.synthesis.readable import SCALED_NAMES
from explorer.errors import ExplorerError
from explorer.systems import get_system

NUMBER = re.compile(r"(?<![\w.])(\d+\.?\d*(?:e[-+]?\d+)?)")


def shown_values(shown, entry: dict, states: dict[str, np.ndarray]) -> np.ndarray:
    """The value of the formula as people read it, at ``states``: the scaled names and R
    as its ``where`` defines them, ``^`` a power."""
    namespace = {"sin": np.sin, "cos": np.cos, "abs": np.abs, "sqrt": np.sqrt,
                 "atan": np.arctan, "max": lambda *a: np.max(np.stack(a), axis=0),
                 "R": lambda a: np.where(a > 0, 1.0 - np.cos(a), 0.0), **states}
    for state, name in SCALED_NAMES.items():
        namespace[name] = states[state] / entry["domain"][state][1]
    body = shown.formula().removeprefix("V = ").replace("^", "**")
    return np.broadcast_to(eval(body, {"__builtins__": {}}, namespace),  # the text shown
                           states["y"].shape)


def entries(system):
    """A cert.json entry of each built-in template and of a formula, random parameters."""
    rng = np.random.default_rng(3)
    domain = {k: list(v) for k, v in system.domain.items()}
    templates = [builtin_template(name, system) for name in
                 ("reach", "quadratic", "poly2", "poly3", "poly4", "polytope")]
    templates.append(expression_template("max(p0*y**2 + p1*y*theta, abs(theta) - p2*sin(theta))",
                                         system))
    for template in templates:
        values = rng.uniform(-1.0, 1.0, len(template.parameters))
        values[1] = 0.0  # a zero coefficient, which the formula leaves out
        candidate = template.instantiate(values)
        yield candidate, {"expression": candidate.text(), "template": template.name,
                          "domain": domain}


@pytest.mark.parametrize("system_name", ["agbot", "gem"])
def test_the_formula_shown_is_the_certificates_expression(system_name):
    system = get_system(system_name)
    rng = np.random.default_rng(0)
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    states = {"y": rng.uniform(ylo, yhi, 500), "theta": rng.uniform(tlo, thi, 500)}
    for candidate, entry in entries(system):
        exact = candidate.values(states)
        full = readable_formula(entry, digits=17)  # every digit: the same function
        assert np.allclose(shown_values(full, entry, states), exact, rtol=1e-9, atol=1e-12), \
            (entry["template"], full)
        shown = readable_formula(entry)  # 4 significant digits: close
        assert np.allclose(shown_values(shown, entry, states), exact, rtol=0,
                           atol=2e-3 * (1 + np.abs(exact).max())), (entry["template"], shown)
        numbers = NUMBER.findall(shown.formula())
        assert numbers and all(len(n.split("e")[0].replace(".", "").lstrip("0")) <= 4
                               for n in numbers), shown


def test_the_formula_names_its_scaled_states_once_and_leaves_zero_terms_out():
    system = get_system("agbot")
    domain = {k: list(v) for k, v in system.domain.items()}
    reach = builtin_template("reach", system).instantiate([1.176, 0.0756, 0.0])
    shown = readable_formula({"expression": reach.text(), "template": "reach",
                              "domain": domain})
    # p0 / R(T) = 1.176 / (1 - cos 30 deg) = 8.778, p1 / sin(T) = 0.1512; p2 = 0 left out
    assert shown.formula() == ("V = max(u + 8.778*R(theta) + 0.1512*sin(theta), "
                               "-u - 0.1512*sin(theta) + 8.778*R(-theta))")
    assert shown.where == ("u = y / 0.228", "R(a) = 1 - cos(a) for a > 0, else 0")
    poly = builtin_template("poly2", system).instantiate([0.0, 0.5, -0.0, 0.0, 1.0])
    shown = readable_formula({"expression": poly.text(), "template": "poly2", "domain": domain})
    assert shown.text() == "V = 0.5*t + t^2, where t = theta / 0.5236"
    # a formula of the user's own keeps the state names it was written in
    own = readable_formula({"expression": "(0.5 * (y ** 2)) + (0.0 * theta)",
                            "template": "p0*y**2 + p1*theta", "domain": domain})
    assert own.text() == "V = 0.5*y^2"
    with pytest.raises(ExplorerError, match="malformed certificate entry"):
        readable_formula({"expression": "y"})
