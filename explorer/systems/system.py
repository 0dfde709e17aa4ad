"""A case study, defined once as expressions, and everything derived from that definition.

A ``System`` holds the controller g(z), the dynamics f(x, u), the ground-truth percept
m*(x), the tracking errors V and the unsafe set, each as an expression tree
(``explorer.systems.expr``). From these it derives, once:

* the closed-loop one-step map f(x, g(z)) and, per tracking error V, the values
  V(m*(x)) ("now") and V(m*(f(x, g(z)))) ("next");
* vectorised numpy functions over batches (``step``, ``control``, ``invariant_margin``...);
* Pyomo expressions per controller branch (``pyomo_invariant``);
* interval enclosures (``enclose_invariant``);
* C source (``c_source``).

Arrays: states are ``(N, 3)`` [x, y, theta] (metres, radians), percepts ``(N, 2)`` [d, psi].
A single state ``(3,)`` or percept ``(2,)`` is accepted and the result keeps that shape.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError
from explorer.systems import c_backend, interval, numpy_backend, pyomo_backend
from explorer.systems import expr as E

STATE_NAMES = ("x", "y", "theta")
PERCEPT_NAMES = ("d", "psi")
# pose_of_percept: Newton iterations, and the percept error (m, rad) that ends them
_POSE_ITERATIONS = 20
_POSE_TOLERANCE = 1e-9


class SystemInputError(ExplorerError, ValueError):
    """Arrays of the wrong shape, or with NaN or infinite entries."""


@dataclass(frozen=True)
class UnsafeBound:
    """The unsafe half-spaces ``|variable| > limit`` (a state is unsafe if any bound is)."""

    variable: str
    limit: float


@dataclass(frozen=True)
class TrackingError:
    name: str
    description: str
    expression: E.Expr  # in the percept variables d, psi


@dataclass(eq=False)
class System:
    """One case study. Build it with the definition; use the derived functions."""

    name: str
    title: str
    constants: dict[str, float]
    control_name: str  # "delta" (steering angle) or "omega" (angular velocity)
    control: E.Expr  # in d, psi; holds one Saturate node
    dynamics: dict[str, E.Expr]  # next x, y, theta in x, y, theta and the control variable
    ground_truth_exprs: dict[str, E.Expr]  # d*, psi* in x, y, theta
    tracking_errors: dict[str, TrackingError]
    unsafe: tuple[UnsafeBound, ...]
    domain: dict[str, tuple[float, float]]  # the partitioned domain over y, theta
    x_range: tuple[float, float]  # range of x used for sampling scenes
    initial_set: dict[str, tuple[float, float]]  # boxes over x, y, theta
    partitions: tuple[str, ...]
    default_invariant: str = "V1"
    notes: str = ""
    scene: str | None = None  # scenes/<scene>.json renders its camera images; None: no scene
    # the shipped CNN it perceives with when no --model is given: the name of its weights
    # (explorer/weights/NAME.pt, "gem" or "agbot"), which also picks what explorer train
    # trains; None: none, perception takes --model
    perception: str | None = None
    # named test sets: environment filter of the scene (None: every environment)
    test_sets: Mapping[str, str | None] = field(default_factory=lambda: {"all": None})
    # sizes of its study (``explorer run``, notebooks) that differ from the generic ones of
    # explorer.pipeline.scales: scale name -> {Scale field: value}; not part of the
    # definition (the steps' keys hold the sizes they use)
    study_scales: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    # how it was loaded (a registered name, package.module:function or FILE.py:function);
    # set by explorer.systems.load_system, not part of the definition
    source: str | None = field(default=None, repr=False)
    _derived: dict[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._check_definition()
        control_var = self.control_name
        next_state = {
            s: E.substitute(self.dynamics[s], {control_var: self.control}) for s in STATE_NAMES
        }
        truth_next = {
            p: E.substitute(self.ground_truth_exprs[p], next_state) for p in PERCEPT_NAMES
        }
        self._derived["next_state"] = next_state
        self._derived["truth_next"] = truth_next
        for v_name, v in self.tracking_errors.items():
            self._derived[f"{v_name}_now"] = E.substitute(v.expression, self.ground_truth_exprs)
            self._derived[f"{v_name}_next"] = E.substitute(v.expression, truth_next)
        (sat,) = E.saturations(self.control)
        self._derived["saturation"] = sat

    def _check_definition(self) -> None:
        if set(self.dynamics) != set(STATE_NAMES):
            raise ValueError(f"{self.name}: dynamics must define {STATE_NAMES}")
        allowed = set(STATE_NAMES) | {self.control_name}
        for s, e in self.dynamics.items():
            if not E.free_variables(e) <= allowed:
                raise ValueError(f"{self.name}: dynamics of {s} uses {E.free_variables(e)}")
        if not E.free_variables(self.control) <= set(PERCEPT_NAMES):
            raise ValueError(f"{self.name}: the controller may use only {PERCEPT_NAMES}")
        if len(E.saturations(self.control)) != 1:
            raise ValueError(f"{self.name}: the controller must hold exactly one saturation")
        if self.default_invariant not in self.tracking_errors:
            raise ValueError(f"{self.name}: unknown default invariant")

    # ----------------------------------------------------------------- derived expressions
    @property
    def branches(self) -> tuple[E.BranchName, ...]:
        """The controller's branches; each is one smooth sub-problem."""
        return E.BRANCHES

    @property
    def saturation(self) -> E.Saturate:
        return self._derived["saturation"]

    def next_state_expressions(self) -> dict[str, E.Expr]:
        """x', y', theta' of f(x, g(z)) in the variables x, y, theta, d, psi."""
        return dict(self._derived["next_state"])

    def invariant_expressions(self, invariant: str) -> tuple[E.Expr, E.Expr]:
        """(V(m*(x)), V(m*(f(x, g(z))))) as expressions in x, y, theta, d, psi."""
        self.check_invariant(invariant)
        return self._derived[f"{invariant}_now"], self._derived[f"{invariant}_next"]

    def check_invariant(self, invariant: str) -> None:
        if invariant not in self.tracking_errors:
            raise ExplorerError(
                f"unknown invariant {invariant!r} for {self.name}; "
                f"choose one of {sorted(self.tracking_errors)}"
            )

    # ----------------------------------------------------------------- numpy functions
    def control_values(self, percepts: npt.ArrayLike) -> np.ndarray:
        """g(z): the control input for each percept, shape (N,)."""
        z, single = _as_batch(percepts, 2, "percepts")
        out = numpy_backend.evaluate(self.control, _percept_env(z))
        return out[0] if single else out

    def branch_of(self, percepts: npt.ArrayLike) -> np.ndarray:
        """The controller branch taken for each percept (names from ``branches``)."""
        z, single = _as_batch(percepts, 2, "percepts")
        index = numpy_backend.branch_index(self.saturation, _percept_env(z))
        names = np.array(E.BRANCHES)[index]
        return names[0] if single else names

    def step(self, states: npt.ArrayLike, percepts: npt.ArrayLike) -> np.ndarray:
        """f(x, g(z)): the next state for each (state, percept) pair, shape (N, 3)."""
        env, single = self._pair_env(states, percepts)
        exprs = self._derived["next_state"]
        out = np.stack(
            [np.broadcast_to(numpy_backend.evaluate(exprs[s], env), env["y"].shape)
             for s in STATE_NAMES],
            axis=-1,
        )
        return out[0] if single else out

    def ground_truth(self, states: npt.ArrayLike) -> np.ndarray:
        """m*(x) = (d*, psi*) for each state, shape (N, 2)."""
        x, single = _as_batch(states, 3, "states")
        env = _state_env(x)
        out = np.stack(
            [np.broadcast_to(numpy_backend.evaluate(self.ground_truth_exprs[p], env),
                             x.shape[:1]) for p in PERCEPT_NAMES],
            axis=-1,
        )
        return out[0] if single else out

    def pose_of_percept(self, x: float, percept: npt.ArrayLike,
                        near: npt.ArrayLike | None = None) -> np.ndarray | None:
        """The state ``(x, y, theta)`` whose ground truth m*(x, y, theta) is ``percept``:
        where the vehicle would be if the percept were true (the UI draws the scene from
        there). Newton's method on (y, theta) from ``near`` (default the origin); exact in
        one step for an affine m* such as the built-ins' (-y, -theta). None when it does not
        converge (m* not invertible there)."""
        z = np.asarray(percept, float).reshape(2)
        state = np.array([float(x), 0.0, 0.0]) if near is None else \
            np.array([float(x), *np.asarray(near, float).reshape(3)[1:]])
        step = 1e-6
        for _ in range(_POSE_ITERATIONS):
            probes = np.stack([state, state + [0, step, 0], state + [0, 0, step]])
            m = self.ground_truth(probes)
            residual = m[0] - z
            if np.all(np.abs(residual) <= _POSE_TOLERANCE):
                return state
            jacobian = np.column_stack([(m[1] - m[0]) / step, (m[2] - m[0]) / step])
            try:
                state[1:] -= np.linalg.solve(jacobian, residual)
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(state)):
                return None
        return None

    def tracking_error(self, invariant: str, percepts: npt.ArrayLike) -> np.ndarray:
        """V(z) for each percept, shape (N,)."""
        self.check_invariant(invariant)
        z, single = _as_batch(percepts, 2, "percepts")
        expression = self.tracking_errors[invariant].expression
        out = np.broadcast_to(numpy_backend.evaluate(expression, _percept_env(z)), z.shape[:1])
        return out[0] if single else np.array(out)

    def invariant_margin(
        self, invariant: str, states: npt.ArrayLike, percepts: npt.ArrayLike
    ) -> np.ndarray:
        """V(m*(x)) - V(m*(f(x, g(z)))): non-negative where the one-step invariant holds."""
        now, nxt = self.invariant_expressions(invariant)
        env, single = self._pair_env(states, percepts)
        shape = env["y"].shape
        margin = np.broadcast_to(numpy_backend.evaluate(now, env), shape) - np.broadcast_to(
            numpy_backend.evaluate(nxt, env), shape
        )
        return margin[0] if single else margin

    def invariant_holds(
        self, invariant: str, states: npt.ArrayLike, percepts: npt.ArrayLike
    ) -> np.ndarray:
        """Whether V(m*(f(x, g(z)))) <= V(m*(x)) for each pair."""
        return self.invariant_margin(invariant, states, percepts) >= 0

    def is_unsafe(self, states: npt.ArrayLike) -> np.ndarray:
        """Whether each state lies in the unsafe set."""
        x, single = _as_batch(states, 3, "states")
        unsafe = np.zeros(x.shape[0], dtype=bool)
        for bound in self.unsafe:
            unsafe |= np.abs(x[:, STATE_NAMES.index(bound.variable)]) > bound.limit
        return unsafe[0] if single else unsafe

    def in_domain(self, states: npt.ArrayLike) -> np.ndarray:
        """Whether each state's (y, theta) lies in the partitioned domain."""
        x, single = _as_batch(states, 3, "states")
        inside = np.ones(x.shape[0], dtype=bool)
        for axis, (lo, hi) in self.domain.items():
            column = x[:, STATE_NAMES.index(axis)]
            inside &= (column >= lo) & (column <= hi)
        return inside[0] if single else inside

    def simulate(
        self,
        initial_states: npt.ArrayLike,
        steps: int,
        perceive: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> np.ndarray:
        """Closed-loop trajectories, shape (N, steps + 1, 3).

        Args:
            initial_states: (N, 3) states.
            steps: number of control periods.
            perceive: maps a batch of states (N, 3) to percepts (N, 2); default perfect
                perception m*.
        """
        x, _ = _as_batch(initial_states, 3, "initial_states")
        if steps < 0:
            raise SystemInputError(f"steps must be >= 0, got {steps}")
        perceive = perceive or self.ground_truth
        trajectory = np.empty((x.shape[0], steps + 1, 3))
        trajectory[:, 0] = x
        for t in range(steps):
            trajectory[:, t + 1] = self.step(trajectory[:, t], perceive(trajectory[:, t]))
        return trajectory

    def _pair_env(self, states, percepts) -> tuple[dict[str, np.ndarray], bool]:
        x, single_x = _as_batch(states, 3, "states")
        z, single_z = _as_batch(percepts, 2, "percepts")
        if x.shape[0] != z.shape[0] and 1 not in (x.shape[0], z.shape[0]):
            raise SystemInputError(
                f"states and percepts differ in length: {x.shape[0]} vs {z.shape[0]}"
            )
        n = max(x.shape[0], z.shape[0])
        env = {k: np.broadcast_to(v, (n,)) for k, v in {**_state_env(x), **_percept_env(z)}.items()}
        return env, single_x and single_z

    # ----------------------------------------------------------------- Pyomo
    def pyomo_invariant(
        self,
        invariant: str,
        env: Mapping[str, Any],
        branch: E.BranchName,
    ) -> tuple[Any, Any, list[pyomo_backend.Guard]]:
        """Smooth Pyomo terms of the invariant on one controller branch.

        Returns ``(S_now, S_next, guards)`` with S = V**2 (smooth for |.| and the 2-norm),
        so ``V(next) > V(now)`` on that branch is ``S_next > S_now`` plus the guards.
        ``env`` binds x, y, theta, d, psi to Pyomo variables or expressions.
        """
        now, nxt = self.invariant_expressions(invariant)
        s_now, guards_now = pyomo_backend.to_pyomo(E.squared(now), env, branch)
        s_next, guards = pyomo_backend.to_pyomo(E.squared(nxt), env, branch)
        return s_now, s_next, guards_now + guards

    # ----------------------------------------------------------------- intervals
    def enclose_invariant(
        self, invariant: str, boxes: Mapping[str, interval.Interval | float]
    ) -> dict[str, interval.Interval]:
        """Enclosures of V(now), V(next) and V(next) - V(now) over boxes of x, y, theta, d, psi.

        The difference is enclosed as one expression, which is no tighter than subtracting
        the two enclosures but keeps a single walk.
        """
        now, nxt = self.invariant_expressions(invariant)
        return {
            "now": interval.enclose(now, boxes),
            "next": interval.enclose(nxt, boxes),
            "increase": interval.enclose(nxt - now, boxes),
        }

    # ----------------------------------------------------------------- C
    def c_source(self, prefix: str | None = None, math: Mapping[str, str] | None = None) -> str:
        """C functions of the system: controller, dynamics, ground truth, tracking errors.

        Functions (with ``prefix`` = the system name by default)::

            double PREFIX_controller(double d, double psi);
            void   PREFIX_dynamics(const double state[3], double u, double next[3]);
            void   PREFIX_ground_truth(const double state[3], double percept[2]);
            double PREFIX_V1(double d, double psi);   (one per tracking error)
            void   PREFIX_step(const double state[3], const double percept[2], double next[3]);
        """
        p = prefix or self.name
        state_names = {s: f"state[{i}]" for i, s in enumerate(STATE_NAMES)}
        percept_names = {"d": "d", "psi": "psi"}
        parts = [
            f"/* Generated by explorer.systems from the definition of '{self.name}'.",
            " * Do not edit: change the system's module instead. */",
            "#include <math.h>",
            "",
            c_backend.c_function(
                f"double {p}_controller(double d, double psi)", self.control, percept_names, math
            ),
            c_backend.c_function(
                f"void {p}_dynamics(const double state[3], double u, double next[3])",
                {f"next[{i}]": self.dynamics[s] for i, s in enumerate(STATE_NAMES)},
                {**state_names, self.control_name: "u"},
                math,
            ),
            c_backend.c_function(
                f"void {p}_ground_truth(const double state[3], double percept[2])",
                {f"percept[{i}]": self.ground_truth_exprs[q] for i, q in enumerate(PERCEPT_NAMES)},
                state_names,
                math,
            ),
        ]
        for v_name, v in self.tracking_errors.items():
            parts.append(
                c_backend.c_function(
                    f"double {p}_{v_name}(double d, double psi)", v.expression, percept_names,
                    math,
                )
            )
        parts.append(
            f"void {p}_step(const double state[3], const double percept[2], double next[3]) {{\n"
            f"    {p}_dynamics(state, {p}_controller(percept[0], percept[1]), next);\n}}\n"
        )
        return "\n".join(parts)

    # ----------------------------------------------------------------- description
    def describe(self) -> dict[str, Any]:
        """Plain data for abstraction.json and reports."""
        return {
            "name": self.name,
            "title": self.title,
            "constants": dict(self.constants),
            "control": self.control_name,
            "domain": {k: list(v) for k, v in self.domain.items()},
            "initial_set": {k: list(v) for k, v in self.initial_set.items()},
            "unsafe": [
                {"variable": b.variable, "abs_greater_than": b.limit} for b in self.unsafe
            ],
            "tracking_errors": {k: v.description for k, v in self.tracking_errors.items()},
            "partitions": list(self.partitions),
        }


def _as_batch(values: npt.ArrayLike, width: int, what: str) -> tuple[np.ndarray, bool]:
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise SystemInputError(f"{what} must be numeric, shape (N, {width})") from None
    single = array.ndim == 1
    if single:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != width:
        raise SystemInputError(
            f"{what} must have shape (N, {width}) or ({width},), got {np.shape(values)}"
        )
    if not np.all(np.isfinite(array)):
        bad = np.flatnonzero(~np.all(np.isfinite(array), axis=1))
        raise SystemInputError(
            f"{what} hold NaN or infinite values (rows {bad[:5].tolist()}"
            f"{'...' if bad.size > 5 else ''})"
        )
    return array, single


def _state_env(x: np.ndarray) -> dict[str, np.ndarray]:
    return {s: x[:, i] for i, s in enumerate(STATE_NAMES)}


def _percept_env(z: np.ndarray) -> dict[str, np.ndarray]:
    return {p: z[:, i] for i, p in enumerate(PERCEPT_NAMES)}


def stanley_tracking_errors(gain: float, speed: float) -> dict[str, TrackingError]:
    """Table 1 of the paper: V1 (Stanley's combined error), V2 |d|, V3 ||(d, psi)||."""
    d, psi = E.Var("d"), E.Var("psi")
    return {
        "V1": TrackingError(
            "V1", "|psi + atan(K d / v)|", E.fabs(psi + E.atan2(gain * d, speed))
        ),
        "V2": TrackingError("V2", "|d|", E.fabs(d)),
        "V3": TrackingError("V3", "||(d, psi)||_2", E.sqrt(E.square(d) + E.square(psi))),
    }


def lane_ground_truth() -> dict[str, E.Expr]:
    """m*(x, y, theta) = (-y, -theta): straight lane or row along +x, centre at y = 0."""
    return {"d": -E.Var("y"), "psi": -E.Var("theta")}


def branch_combinations(root: E.Expr) -> list[dict[int, E.BranchName]]:
    """Every assignment of a branch to each Saturate node of ``root``."""
    nodes = E.saturations(root)
    return [
        {id(n): b for n, b in zip(nodes, combo)}
        for combo in itertools.product(E.BRANCHES, repeat=len(nodes))
    ]


DEG = math.pi / 180.0
