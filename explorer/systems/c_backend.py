"""C source for a system's controller, dynamics, ground truth and tracking errors.

Expressions become straight-line C with one temporary per shared node and full
parentheses; a Saturate node becomes the if / else-if chain of the paper's listing. The
names of the math functions are parameters, so the CBMC harness can substitute its own
sound encodings of sin, cos and atan2.
"""

from __future__ import annotations

from collections.abc import Mapping

from explorer.systems import expr as E

LIBM = {"sin": "sin", "cos": "cos", "atan2": "atan2", "fabs": "fabs", "sqrt": "sqrt"}


def c_literal(value: float) -> str:
    """A C double literal that reads back as exactly ``value``."""
    text = repr(float(value))
    if text in ("inf", "-inf", "nan"):
        raise ValueError(f"cannot write {text} as a C literal")
    if "e" not in text and "." not in text:
        text += ".0"
    return text


class _Emitter:
    def __init__(self, names: Mapping[str, str], math: Mapping[str, str], indent: str) -> None:
        self.names = names
        self.math = {**LIBM, **math}
        self.indent = indent
        self.lines: list[str] = []
        self.memo: dict[int, str] = {}
        self.counter = 0

    def temp(self, code: str) -> str:
        name = f"t{self.counter}"
        self.counter += 1
        self.lines.append(f"{self.indent}const double {name} = {code};")
        return name

    def emit(self, node: E.Expr) -> str:
        key = id(node)
        if key in self.memo:
            return self.memo[key]
        kind = type(node)
        m = self.math
        if kind is E.Const:
            out = c_literal(node.value)
        elif kind is E.Var:
            try:
                out = self.names[node.name]
            except KeyError:
                raise KeyError(f"no C name given for variable {node.name!r}") from None
        elif kind in (E.Add, E.Sub, E.Mul, E.Div):
            op = {E.Add: "+", E.Sub: "-", E.Mul: "*", E.Div: "/"}[kind]
            out = self.temp(f"({self.emit(node.a)} {op} {self.emit(node.b)})")
        elif kind is E.Neg:
            out = self.temp(f"(-{self.emit(node.a)})")
        elif kind is E.Square:
            a = self.emit(node.a)
            out = self.temp(f"({a} * {a})")
        elif kind in (E.Sqrt, E.Abs, E.Sin, E.Cos):
            fn = {E.Sqrt: "sqrt", E.Abs: "fabs", E.Sin: "sin", E.Cos: "cos"}[kind]
            out = self.temp(f"{m[fn]}({self.emit(node.a)})")
        elif kind is E.Atan2:
            out = self.temp(f"{m['atan2']}({self.emit(node.a)}, {self.emit(node.b)})")
        elif kind is E.Saturate:
            out = self.saturate(node)
        else:
            raise TypeError(f"no C rule for {kind.__name__}")
        self.memo[key] = out
        return out

    def saturate(self, node: E.Saturate) -> str:
        arg = self.emit(node.arg)
        name = f"t{self.counter}"
        self.counter += 1
        limit = c_literal(node.limit)
        ind = self.indent
        self.lines.append(f"{ind}double {name};")
        # Each branch's code goes inside its block, so only the taken branch runs.
        blocks = []
        for branch in ("saturated_high", "saturated_low", "unsaturated"):
            inner = _Emitter(self.names, self.math, ind + "    ")
            inner.memo = dict(self.memo)
            inner.counter = self.counter
            value = inner.emit(node.branch(branch))
            self.counter = inner.counter
            blocks.append(inner.lines + [f"{ind}    {name} = {value};"])
        self.lines.append(f"{ind}if ({arg} >= {limit}) {{")
        self.lines.extend(blocks[0])
        self.lines.append(f"{ind}}} else if ({arg} <= -{limit}) {{")
        self.lines.extend(blocks[1])
        self.lines.append(f"{ind}}} else {{")
        self.lines.extend(blocks[2])
        self.lines.append(f"{ind}}}")
        return name


def c_function(
    signature: str,
    outputs: Mapping[str, E.Expr] | E.Expr,
    names: Mapping[str, str],
    math: Mapping[str, str] | None = None,
) -> str:
    """A C function whose body computes the expressions.

    Args:
        signature: e.g. ``"double controller(double d, double psi)"``.
        outputs: one expression (returned) or ``{c_lvalue: expr}`` assignments
            (e.g. ``{"next[1]": y_next}``) for a void function.
        names: variable name -> C expression reading it (e.g. ``{"y": "state[1]"}``).
        math: replacements for libm names (``{"sin": "cbmc_sin"}``).
    """
    emitter = _Emitter(names, math or {}, "    ")
    if isinstance(outputs, E.Expr):
        value = emitter.emit(outputs)
        tail = [f"    return {value};"]
    else:
        values = {lvalue: emitter.emit(e) for lvalue, e in outputs.items()}
        tail = [f"    {lvalue} = {value};" for lvalue, value in values.items()]
    return "\n".join([f"{signature} {{", *emitter.lines, *tail, "}"]) + "\n"
