"""Environment parameter spaces: named parameters, their values, and a distribution.

An environment value is one choice per parameter, written as a label such as
``"road=2lane,light=day"`` (GEM) or ``"field=baby"`` (AgBot): ``name=value`` pairs joined by
commas, in the order the scene specification lists the parameters. The label is what the
samples table stores in its ``env`` column.

Each parameter value carries a *patch*: a nested dict deep-merged over the scene's ``base``
configuration (``scenes/<system>.json``). Adding a value (say, wet asphalt) is one new entry
in that file; nothing in the code names the values.

This module is pure Python (no pybullet), so the samples table and the CSV importer can use
the label helpers without the renderer.
"""

from __future__ import annotations

import copy
import itertools
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from explorer.errors import ExplorerError

_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")


def parse_env(label: str) -> dict[str, str]:
    """``"road=2lane,light=day"`` -> ``{"road": "2lane", "light": "day"}`` (syntax only).

    Raises:
        ExplorerError: for an empty label, a pair without ``=``, a repeated name, or names
            and values with characters other than letters, digits and ``_ . -``.
    """
    text = str(label).strip()
    if not text:
        raise ExplorerError("empty environment label; expected e.g. 'road=2lane,light=day'")
    values: dict[str, str] = {}
    for pair in text.split(","):
        name, sep, value = (s.strip() for s in pair.partition("="))
        if not sep or not _NAME.match(name) or not _NAME.match(value):
            raise ExplorerError(
                f"bad environment label {label!r}: expected name=value pairs joined by commas, "
                "e.g. 'road=2lane,light=day'"
            )
        if name in values:
            raise ExplorerError(f"bad environment label {label!r}: {name!r} given twice")
        values[name] = value
    return values


def format_env(values: Mapping[str, str], order: Sequence[str] | None = None) -> str:
    """``{"road": "2lane", "light": "day"}`` -> ``"road=2lane,light=day"``.

    Args:
        values: one value per parameter name.
        order: parameter order of the label; default: the mapping's own order.
    """
    names = list(order) if order is not None else list(values)
    missing = [n for n in names if n not in values]
    extra = [n for n in values if n not in names]
    if missing or extra:
        raise ExplorerError(f"environment {dict(values)} does not match parameters {names}")
    for name in names:
        if not _NAME.match(name) or not _NAME.match(str(values[name])):
            raise ExplorerError(f"bad environment name or value: {name}={values[name]!r}")
    return ",".join(f"{n}={values[n]}" for n in names)


def env_matches(label: str, selection: Mapping[str, str | Iterable[str]]) -> bool:
    """Whether ``label`` agrees with ``selection`` on every parameter the selection names.

    A label that is not ``name=value`` pairs (``explorer import`` takes any text) names no
    parameter: it matches only the empty selection."""
    if not selection:
        return True
    try:
        values = parse_env(label)
    except ExplorerError:
        return False
    for name, wanted in selection.items():
        allowed = {wanted} if isinstance(wanted, str) else set(wanted)
        if values.get(name) not in allowed:
            return False
    return True


Selection = str | Sequence[str] | Mapping[str, Any] | None


def parse_selection(text: Selection) -> dict[str, tuple[str, ...]]:
    """A user's environment filter -> ``{name: (allowed values...)}``.

    Accepts ``"road=2lane"``, ``"road=2lane,light=day"``, ``"road=2lane|4lane"`` (several
    values of one parameter), a list of such strings (a repeated ``--env`` option), or a
    mapping. Only the syntax is checked here; ``EnvironmentSpace.restrict`` checks names.
    """
    if text is None:
        return {}
    if isinstance(text, Mapping):
        return {
            str(k): (v,) if isinstance(v, str) else tuple(str(x) for x in v)
            for k, v in text.items()
        }
    parts = [text] if isinstance(text, str) else list(text)
    out: dict[str, tuple[str, ...]] = {}
    for part in parts:
        for pair in str(part).split(","):
            if not pair.strip():
                continue
            name, sep, value = (s.strip() for s in pair.partition("="))
            choices = tuple(v.strip() for v in value.split("|"))
            if not sep or not _NAME.match(name) or not all(_NAME.match(c) for c in choices):
                raise ExplorerError(
                    f"bad environment filter {part!r}: expected name=value "
                    "(e.g. road=2lane, or road=2lane|4lane for several values)"
                )
            if name in out:
                raise ExplorerError(f"bad environment filter: {name!r} given twice")
            out[name] = choices
    return out


def deep_merge(base: Mapping[str, Any], patch: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``patch`` merged in (nested dicts merge; other values replace)."""
    out = copy.deepcopy(dict(base))
    for key, value in patch.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


@dataclass(frozen=True)
class Parameter:
    """One environment parameter: its values (in order), their weights and patches."""

    name: str
    values: tuple[str, ...]
    weights: tuple[float, ...]  # sum to 1
    patches: tuple[Mapping[str, Any], ...]
    description: str = ""

    def patch(self, value: str) -> Mapping[str, Any]:
        return self.patches[self.values.index(value)]


@dataclass(frozen=True)
class EnvironmentSpace:
    """A named parameter space with a product distribution (independent parameters).

    Build it from a scene specification's ``"environment"`` section with ``from_json``.
    """

    system: str
    parameters: tuple[Parameter, ...]

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_json(cls, system: str, spec: Mapping[str, Any]) -> EnvironmentSpace:
        """From ``{"road": {"values": {"2lane": {patch}, ...}, "weights": {...}}, ...}``.

        ``weights`` is optional (uniform by default) and maps values to non-negative numbers.
        """
        params = []
        for name, entry in spec.items():
            if not _NAME.match(name):
                raise ExplorerError(f"{system}: bad environment parameter name {name!r}")
            values = entry.get("values") or {}
            if not values:
                raise ExplorerError(f"{system}: environment parameter {name!r} has no values")
            names = tuple(values)
            for v in names:
                if not _NAME.match(v):
                    raise ExplorerError(f"{system}: bad value name {name}={v!r}")
            raw = entry.get("weights") or {}
            unknown = set(raw) - set(names)
            if unknown:
                raise ExplorerError(
                    f"{system}: weights for unknown {name} values {sorted(unknown)}"
                )
            w = np.array([float(raw.get(v, 1.0)) for v in names])
            if (w < 0).any() or w.sum() <= 0:
                raise ExplorerError(f"{system}: weights of {name!r} must be >= 0, not all 0")
            params.append(
                Parameter(
                    name,
                    names,
                    tuple(float(x) for x in w / w.sum()),
                    tuple(values[v] or {} for v in names),
                    str(entry.get("description", "")),
                )
            )
        if not params:
            raise ExplorerError(f"{system}: the environment has no parameters")
        return cls(system, tuple(params))

    # ------------------------------------------------------------------ queries
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def parameter(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise ExplorerError(
            f"unknown environment parameter {name!r} for {self.system}; "
            f"known: {', '.join(self.names)}"
        )

    def labels(self) -> list[str]:
        """Every environment value with non-zero probability, in parameter order."""
        choices = [[v for v, w in zip(p.values, p.weights) if w > 0] for p in self.parameters]
        return [
            format_env(dict(zip(self.names, combo)), self.names)
            for combo in itertools.product(*choices)
        ]

    def parse(self, label: str) -> dict[str, str]:
        """Label -> values, checked against this space (every parameter, known values)."""
        values = parse_env(label)
        if set(values) != set(self.names):
            raise ExplorerError(
                f"environment {label!r} must give exactly the parameters {', '.join(self.names)}"
            )
        for name, value in values.items():
            self._check_value(name, value)
        return {n: values[n] for n in self.names}

    def format(self, values: Mapping[str, str]) -> str:
        for name, value in values.items():
            self._check_value(name, value)
        return format_env(values, self.names)

    def probability(self, label: str) -> float:
        values = self.parse(label)
        prob = 1.0
        for p in self.parameters:
            prob *= p.weights[p.values.index(values[p.name])]
        return prob

    def _check_value(self, name: str, value: str) -> None:
        param = self.parameter(name)
        if value not in param.values:
            raise ExplorerError(
                f"unknown value {name}={value!r} for {self.system}; "
                f"known values of {name}: {', '.join(param.values)}"
            )

    # ------------------------------------------------------------------ distribution
    def restrict(self, selection: Selection) -> EnvironmentSpace:
        """The space with some parameters limited to the selected values (re-weighted).

        ``selection`` as in ``parse_selection``: ``"road=2lane"``, ``["road=2lane",
        "light=day"]``, ``{"road": ["2lane", "4lane"]}``.
        """
        chosen = parse_selection(selection)
        for name, values in chosen.items():
            for value in values:
                self._check_value(name, value)
        params = []
        for p in self.parameters:
            if p.name not in chosen:
                params.append(p)
                continue
            keep = [v in chosen[p.name] for v in p.values]
            w = np.array([wt if k else 0.0 for wt, k in zip(p.weights, keep)])
            if w.sum() <= 0:  # selected values that had weight 0: make them uniform
                w = np.array(keep, dtype=float)
            params.append(
                Parameter(
                    p.name, p.values, tuple(float(x) for x in w / w.sum()), p.patches, p.description
                )
            )
        return EnvironmentSpace(self.system, tuple(params))

    def sample(self, rng: np.random.Generator) -> str:
        """One label drawn from the distribution (one uniform draw per parameter)."""
        values = {}
        for p in self.parameters:
            u = rng.random()
            index = int(np.searchsorted(np.cumsum(p.weights), u, side="right"))
            index = min(index, len(p.values) - 1)
            while p.weights[index] == 0:  # guard against rounding at the top end
                index -= 1
            values[p.name] = p.values[index]
        return format_env(values, self.names)

    def configuration(self, label: str, base: Mapping[str, Any]) -> dict[str, Any]:
        """``base`` with the patches of ``label``'s values merged in, in parameter order."""
        values = self.parse(label)
        config = deep_merge(base, {})
        for p in self.parameters:
            config = deep_merge(config, p.patch(values[p.name]))
        return config

    def to_json(self) -> dict[str, Any]:
        """Parameters, values and weights (not the patches): for manifests and the UI."""
        return {
            p.name: {"values": list(p.values), "weights": [round(w, 12) for w in p.weights]}
            for p in self.parameters
        }
