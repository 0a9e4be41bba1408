"""A small expression grammar for fields that are formulas of position (scene files are data).

An expression is parsed with Python's ``ast`` in ``eval`` mode and then checked against a
whitelist before anything is evaluated; it is never passed to ``eval``/``exec``. Grammar:

    expr  := number | name | expr op expr | -expr | +expr | func(expr, ...) | (expr)
    op    := + - * / ** %   and the comparisons < <= > >= (1.0 where true, else 0.0)
    name  := x y z (world position)  nx ny nz (surface normal)  t (time)  pi  e
    func  := sin cos tan asin acos atan atan2 exp log sqrt abs floor fract min max clamp
             mix step smoothstep pow

Everything is evaluated on float64 numpy arrays (no Python integers: ``9**9**9`` is inf, not a
hang); limits on length, node count and nesting keep hostile input cheap; results must be
finite where the field is used (checked by ``fields``).
"""
from __future__ import annotations

import ast

import numpy as np

MAX_LENGTH = 1000
MAX_NODES = 400
MAX_DEPTH = 40
VARIABLES = ("x", "y", "z", "nx", "ny", "nz", "t")
CONSTANTS = {"pi": np.pi, "e": np.e}


def _fract(a):
    return a - np.floor(a)


def _smoothstep(e0, e1, x):
    u = np.clip((x - e0) / np.where(e1 == e0, 1.0, e1 - e0), 0.0, 1.0)
    return u * u * (3 - 2 * u)


FUNCTIONS = {  # name -> (callable, number of arguments)
    "sin": (np.sin, 1), "cos": (np.cos, 1), "tan": (np.tan, 1), "asin": (np.arcsin, 1),
    "acos": (np.arccos, 1), "atan": (np.arctan, 1), "atan2": (np.arctan2, 2),
    "exp": (np.exp, 1), "log": (np.log, 1), "sqrt": (np.sqrt, 1), "abs": (np.abs, 1),
    "floor": (np.floor, 1), "fract": (_fract, 1), "min": (np.minimum, 2),
    "max": (np.maximum, 2), "clamp": (lambda a, lo, hi: np.clip(a, lo, hi), 3),
    "mix": (lambda a, b, s: a + (b - a) * s, 3), "step": (lambda e, x: (x >= e) * 1.0, 2),
    "smoothstep": (_smoothstep, 3), "pow": (np.power, 2),
}
_BINOPS = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide,
           ast.Pow: np.power, ast.Mod: np.mod}
_CMPOPS = {ast.Lt: np.less, ast.LtE: np.less_equal, ast.Gt: np.greater, ast.GtE: np.greater_equal}


class ExpressionError(ValueError):
    pass


class Expression:
    """A checked expression; call it with arrays of the variables it uses."""

    def __init__(self, text: str):
        if not isinstance(text, str):
            raise ExpressionError(f"an expression must be a string, got {type(text).__name__}")
        if len(text) > MAX_LENGTH:
            raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
        try:
            tree = ast.parse(text.strip(), mode="eval")
        except (SyntaxError, ValueError, RecursionError, MemoryError) as e:
            raise ExpressionError(f"cannot parse expression {text!r}: {e}") from None
        self.text = text
        self.nodes = 0
        self.names = set()
        self._check(tree.body, 0)
        self.tree = tree.body

    def _check(self, n, depth):
        self.nodes += 1
        if self.nodes > MAX_NODES or depth > MAX_DEPTH:
            raise ExpressionError(f"expression too complex (over {MAX_NODES} nodes or nesting "
                                  f"deeper than {MAX_DEPTH}): {self.text[:60]!r}")
        if isinstance(n, ast.Constant):
            if isinstance(n.value, bool) or not isinstance(n.value, (int, float)):
                raise ExpressionError(f"only numbers are allowed as constants, got "
                                      f"{str(n.value)[:40]!r}")
            try:
                ok = np.isfinite(float(n.value))
            except OverflowError:
                ok = False
            if not ok:
                raise ExpressionError(f"number {str(n.value)[:20]}... is out of the float64 "
                                      "range (finite numbers up to 1.8e308)")
        elif isinstance(n, ast.Name):
            if n.id not in VARIABLES and n.id not in CONSTANTS:
                raise ExpressionError(f"unknown name {n.id!r}; allowed: "
                                      f"{', '.join(VARIABLES + tuple(CONSTANTS))}")
            self.names.add(n.id)
        elif isinstance(n, ast.BinOp) and type(n.op) in _BINOPS:
            self._check(n.left, depth + 1)
            self._check(n.right, depth + 1)
        elif isinstance(n, ast.UnaryOp) and isinstance(n.op, (ast.USub, ast.UAdd)):
            self._check(n.operand, depth + 1)
        elif isinstance(n, ast.Compare) and len(n.ops) == 1 and type(n.ops[0]) in _CMPOPS:
            self._check(n.left, depth + 1)
            self._check(n.comparators[0], depth + 1)
        elif isinstance(n, ast.Call):
            if not isinstance(n.func, ast.Name) or n.func.id not in FUNCTIONS:
                name = n.func.id if isinstance(n.func, ast.Name) else ast.dump(n.func)[:40]
                raise ExpressionError(f"unknown function {name!r}; allowed: "
                                      f"{', '.join(sorted(FUNCTIONS))}")
            if n.keywords:
                raise ExpressionError("keyword arguments are not allowed")
            want = FUNCTIONS[n.func.id][1]
            if len(n.args) != want:
                raise ExpressionError(f"{n.func.id}() takes {want} argument(s), "
                                      f"got {len(n.args)}")
            for a in n.args:
                self._check(a, depth + 1)
        else:
            raise ExpressionError(f"{type(n).__name__} is not allowed in an expression "
                                  f"({self.text[:60]!r})")

    def __call__(self, **env) -> np.ndarray:
        shape = np.broadcast(*[np.asarray(v) for v in env.values()]).shape if env else ()
        env = {k: np.asarray(v, np.float64) for k, v in env.items()}
        with np.errstate(all="ignore"):
            out = self._eval(self.tree, env)
        return np.broadcast_to(np.asarray(out, np.float64), shape).copy()

    def _eval(self, n, env):
        if isinstance(n, ast.Constant):
            return np.float64(n.value)
        if isinstance(n, ast.Name):
            if n.id in CONSTANTS:
                return np.float64(CONSTANTS[n.id])
            if n.id not in env:
                raise ExpressionError(f"variable {n.id!r} is not available here")
            return env[n.id]
        if isinstance(n, ast.BinOp):
            return _BINOPS[type(n.op)](self._eval(n.left, env), self._eval(n.right, env))
        if isinstance(n, ast.UnaryOp):
            v = self._eval(n.operand, env)
            return -v if isinstance(n.op, ast.USub) else v
        if isinstance(n, ast.Compare):
            return _CMPOPS[type(n.ops[0])](self._eval(n.left, env),
                                          self._eval(n.comparators[0], env)) * 1.0
        f = FUNCTIONS[n.func.id][0]
        return f(*(self._eval(a, env) for a in n.args))
