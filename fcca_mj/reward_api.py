"""Loading, validating and sandboxing reward files.

A reward file is plain Python that defines ``compute_reward(obs)`` (see
docs/reward_api.md). Reward files come from an untrusted source (an LLM), so a
file goes through three gates before it is used:

1. A static ``ast`` pass of our own (`check_source`): the *whitelist* of what a
   file may name. Free names must be ``np``, ``math``, a small set of safe
   builtins or something the file binds itself; ``np.X`` / ``np.linalg.X`` /
   ``math.X`` must be on the numpy / math whitelists; every other attribute
   name must be an observation field or a whitelisted array / container
   method. Imports, dunder and private names, ``exec``/``eval``/``open``/
   ``getattr`` and friends, attribute assignment, classes, ``global`` and bare
   ``except:`` are refused. The first problem (in source order) becomes one
   `RewardRejected` naming the line and the rule.
2. RestrictedPython's ``RestrictingNodeTransformer`` (as the compile policy):
   its own refusals are reused (rule ``restricted-python``) and it rewrites
   attribute, item, iteration and in-place access into calls of guards that
   this module provides at run time (``_getattr_``, ``_getitem_``,
   ``_write_``, ...). Our subclass of the policy also injects a ``_tick_()``
   call at the start of every loop body, function body, lambda and
   comprehension: a CPU-time deadline, so a reward that loops or recurses
   forever is interrupted (the loaded code cannot name or catch it).
3. A run on sample observations (`compile_reward`): the file is executed in a
   namespace holding only the whitelisted names, ``compute_reward`` is called on
   several `sample_reward_obs` draws plus edge cases (nothing nearby, at rest
   at the goal, in contact), and refused on a wrong return type or shape,
   NaN/inf, an exception, or a mean call time over ``time_limit_s``.

The run-time guards are the real sandbox (the static pass can be fooled by
aliasing, e.g. ``a = np; a.load``, but the guard refuses ``load`` on the numpy
namespace whatever it is called); the static pass gives the clear message.
"""

from __future__ import annotations

import ast
import builtins as _py_builtins
import dataclasses
import difflib
import math
import operator
import threading
import time
import types
from pathlib import Path
from typing import Any

import numpy as np
from RestrictedPython import compile_restricted_exec
from RestrictedPython.Guards import guarded_iter_unpack_sequence, guarded_unpack_sequence
from RestrictedPython.transformer import IOPERATOR_TO_STR, RestrictingNodeTransformer

from fcca_mj import REWARDS
from fcca_mj.observe import OBS_CLASSES, RewardObs, sample_reward_obs

__all__ = [
    "RewardRejected", "RewardError", "RewardFunction", "check_source", "compile_reward", "load_reward",
    "render_template", "template_weights", "TEMPLATE_PATH", "NUMPY_NAMES", "LINALG_NAMES", "MATH_NAMES",
    "BUILTIN_NAMES", "allowed_names",
]

TEMPLATE_PATH = REWARDS / "template" / "reward.py"
MAX_SOURCE_CHARS = 100_000
MAX_ARRAY_ELEMENTS = 10_000  # cap on arrays built by np.zeros/ones/full/empty/arange/linspace/eye/identity/broadcast_to
MAX_OPERAND = 1_000_000  # cap on operands of dot/matmul/einsum/linalg and on the output of outer/diag
MAX_SEQUENCE = 100_000  # cap on `[0] * n`, `"a" * n` and range()
MAX_INT_BITS = 10_000  # cap on the result of int ** int and int << int
N_SAMPLE_SEEDS = 6
HARD_LIMIT_FACTOR = 10.0  # a single call is interrupted after max(HARD_LIMIT_FACTOR x time_limit_s, HARD_LIMIT_MIN_S)
HARD_LIMIT_MIN_S = 0.25  # of CPU time
_clock = time.thread_time  # CPU time of the calling thread: not inflated by other processes on a busy machine

# --- errors --------------------------------------------------------------------------------------------


def _format(filename: str, line: int | None, message: str, rule: str) -> str:
    where = f"{filename} line {line}" if line else filename
    return f"{where}: {message} (rule: {rule})"


class RewardRejected(ValueError):
    """A reward file refused before use; str() is one clear message naming the line and the rule."""

    def __init__(self, message: str, line: int | None = None, rule: str = "invalid", filename: str = "reward.py"):
        self.detail, self.line, self.rule, self.filename = message, line, rule, filename
        super().__init__(_format(filename, line, message, rule))

    def __reduce__(self):
        return type(self), (self.detail, self.line, self.rule, self.filename)


class RewardError(RuntimeError):
    """A validated reward failed while in use (raised, timed out, returned a wrong shape or non-finite value)."""

    def __init__(self, message: str, line: int | None = None, rule: str = "runtime-error", filename: str = "reward.py"):
        self.detail, self.line, self.rule, self.filename = message, line, rule, filename
        super().__init__(_format(filename, line, message, rule))

    def __reduce__(self):
        return type(self), (self.detail, self.line, self.rule, self.filename)


class RewardTimeout(BaseException):
    """Raised inside sandboxed code by `_tick_` once the call's CPU-time budget is spent.

    A BaseException: the sandbox provides no name that can catch it (no bare ``except:``, no
    ``BaseException``), so loaded code cannot swallow it.
    """


class _Problem(Exception):
    def __init__(self, message: str, line: int | None, rule: str):
        super().__init__(message)
        self.message, self.line, self.rule = message, line, rule


# --- whitelists ----------------------------------------------------------------------------------------

_NUMPY_CANDIDATES = frozenset("""
abs absolute add subtract multiply divide true_divide floor_divide negative positive power float_power mod fmod
remainder divmod sign square sqrt cbrt exp exp2 expm1 log log2 log10 log1p reciprocal sin cos tan arcsin arccos
arctan arctan2 sinh cosh tanh arcsinh arccosh arctanh hypot deg2rad rad2deg degrees radians sinc heaviside copysign
maximum minimum fmax fmin clip floor ceil round around rint trunc fix isfinite isinf isnan isclose allclose
array_equal nan_to_num logical_and logical_or logical_not logical_xor greater greater_equal less less_equal equal
not_equal where select interp
sum prod mean median std var min max amin amax argmin argmax any all cumsum cumprod count_nonzero average nansum
nanmean nanmin nanmax nanmedian nanstd ptp percentile quantile diff
array asarray asanyarray ascontiguousarray zeros ones full empty zeros_like ones_like full_like empty_like arange
linspace eye identity stack vstack hstack column_stack concatenate broadcast_to broadcast_arrays atleast_1d
atleast_2d diag diagonal
reshape ravel squeeze expand_dims transpose swapaxes moveaxis take take_along_axis sort argsort partition
argpartition nonzero flatnonzero argwhere unique roll flip fliplr flipud triu tril outer inner dot vdot matmul
einsum cross trace linalg errstate
pi e inf nan newaxis euler_gamma
float64 float32 int64 int32 bool_
""".split())
NUMPY_NAMES = frozenset(n for n in _NUMPY_CANDIDATES if hasattr(np, n))

LINALG_NAMES = frozenset(n for n in """
norm det inv pinv solve eig eigh eigvals eigvalsh svd matrix_rank cond vector_norm matrix_norm
""".split() if hasattr(np.linalg, n))

MATH_NAMES = frozenset(n for n in """
pi e tau inf nan sqrt exp expm1 log log2 log10 log1p pow sin cos tan asin acos atan atan2 sinh cosh tanh asinh acosh
atanh hypot dist floor ceil trunc fabs fmod copysign isfinite isinf isnan isclose degrees radians erf erfc fsum prod
""".split() if hasattr(math, n))

# attributes allowed on values that are not a provided namespace or an observation dataclass
VALUE_ATTRIBUTES = frozenset("""
shape ndim size dtype T real imag sum mean std var min max argmin argmax any all prod cumsum cumprod clip round
astype reshape ravel flatten copy squeeze transpose swapaxes item tolist nonzero dot sort argsort conj trace
diagonal take fill
items keys values get update setdefault pop append extend insert index count remove reverse
reduce accumulate outer
""".split())

_OBS_FIELDS = {cls: frozenset(f.name for f in dataclasses.fields(cls)) for cls in OBS_CLASSES}
OBS_FIELD_NAMES = frozenset().union(*_OBS_FIELDS.values())
# On the observation dataclasses only their own fields; on anything else (values, and duck-typed
# observation views such as the task's per-env EnvObsView) the whitelisted methods plus the field
# names: plain data names that no reachable object uses for anything dangerous.
_GENERIC_ATTRIBUTES = VALUE_ATTRIBUTES | OBS_FIELD_NAMES

def _limited_range(*args):
    """range() of at most MAX_SEQUENCE elements (list(range(10**9)) would exhaust memory before any deadline)."""
    r = range(*args)
    if len(r) > MAX_SEQUENCE:
        raise ValueError(f"range() of {len(r)} elements; at most {MAX_SEQUENCE} are allowed in a reward file")
    return r


# Single C-level operations cannot be interrupted by the deadline; these guard the ones that can take
# minutes or exhaust memory from a one-line expression. The policy routes `*`, `**` and `<<` through them.
_SEQUENCES = (str, bytes, list, tuple)
_INTS = (int, np.integer)


def _guarded_mul(a, b):
    if isinstance(a, _SEQUENCES) or isinstance(b, _SEQUENCES):
        seq, k = (a, b) if isinstance(a, _SEQUENCES) else (b, a)
        if isinstance(k, _INTS) and len(seq) * int(k) > MAX_SEQUENCE:
            raise ValueError(f"repeating a sequence to {len(seq) * int(k)} elements; at most {MAX_SEQUENCE} are "
                             "allowed")
    return a * b


def _guarded_pow(a, b, *mod):
    if isinstance(a, _INTS) and isinstance(b, _INTS) and not mod and b > 0 and abs(int(a)) > 1 \
            and int(b) * math.log2(abs(int(a))) > MAX_INT_BITS:
        raise ValueError(f"an integer power of more than {MAX_INT_BITS} bits; use floats (e.g. 2.0 ** n)")
    return pow(a, b, *mod)


def _guarded_lshift(a, b):
    if isinstance(a, _INTS) and isinstance(b, _INTS) and int(b) > MAX_INT_BITS:
        raise ValueError(f"an integer shift of more than {MAX_INT_BITS} bits")
    return a << b


_EXCEPTIONS = ("ArithmeticError", "AssertionError", "Exception", "FloatingPointError", "IndexError", "KeyError",
               "LookupError", "NotImplementedError", "OverflowError", "RuntimeError", "TypeError", "ValueError",
               "ZeroDivisionError")
_BUILTINS = {name: getattr(_py_builtins, name) for name in (
    "abs", "all", "any", "bool", "dict", "divmod", "enumerate", "filter", "float", "frozenset", "int", "isinstance",
    "len", "list", "map", "max", "min", "pow", "reversed", "round", "set", "slice", "sorted", "str", "sum", "tuple",
    "zip", *_EXCEPTIONS)}
_BUILTINS["range"] = _limited_range
_BUILTINS["pow"] = _guarded_pow
BUILTIN_NAMES = frozenset(_BUILTINS) | {"None", "True", "False"}
PROVIDED_NAMES = BUILTIN_NAMES | {"np", "math"}

# names refused wherever they appear, with the rule they break (everything else unknown is `unknown-name`)
_FORBIDDEN = {
    "__import__": "no-import", "importlib": "no-import",
    "exec": "no-exec", "eval": "no-exec", "compile": "no-exec",
    "open": "no-io", "input": "no-io", "print": "no-io", "breakpoint": "no-io", "help": "no-io", "exit": "no-io",
    "quit": "no-io",
}
for _name in ("getattr", "setattr", "delattr", "hasattr", "globals", "locals", "vars", "dir", "type", "object",
              "super", "id", "memoryview", "classmethod", "staticmethod", "property", "builtins", "__builtins__"):
    _FORBIDDEN[_name] = "no-introspection"
_FORBIDDEN_WHY = {
    "no-import": "imports are not allowed; `np` (numpy) and `math` are provided by the loader",
    "no-exec": "running generated code is not allowed",
    "no-io": "input/output is not allowed (return values as reward components instead of printing them)",
    "no-introspection": "namespace and attribute introspection is not allowed",
}


def allowed_names() -> dict[str, list[str]]:
    """The whitelists, e.g. for a prompt: names a reward file may use."""
    return {"builtins": sorted(BUILTIN_NAMES), "np": sorted(NUMPY_NAMES), "np.linalg": sorted(LINALG_NAMES),
            "math": sorted(MATH_NAMES), "attributes": sorted(VALUE_ATTRIBUTES | OBS_FIELD_NAMES)}


# --- the namespaces handed to the loaded code ----------------------------------------------------------


class _Namespace:
    """A read-only module stand-in exposing only whitelisted members."""

    __slots__ = ("_label", "_members")

    def __init__(self, label: str, members: dict[str, Any]):
        object.__setattr__(self, "_label", label)
        object.__setattr__(self, "_members", types.MappingProxyType(dict(members)))

    def __getattr__(self, attr):
        try:
            return self._members[attr]
        except KeyError:
            raise AttributeError(f"{self._label}.{attr} is not provided") from None

    def __setattr__(self, attr, value):
        raise AttributeError(f"{self._label} is read-only")

    def __repr__(self):
        return f"<sandboxed {self._label}>"


def _sized(fn, size_of, limit: int = MAX_ARRAY_ELEMENTS, what: str = "build"):
    def wrapper(*args, **kwargs):
        n = size_of(*args, **kwargs)
        if n > limit:
            raise ValueError(f"np.{fn.__name__} would {what} {n:.0f} elements; at most {limit} are allowed")
        return fn(*args, **kwargs)
    wrapper.__name__ = fn.__name__
    return wrapper


def _shape_size(shape, *args, **kwargs):
    return float(np.prod(np.asarray(shape, dtype=float))) if np.ndim(shape) else float(shape)


def _arange_size(*args, **kwargs):
    vals = list(args) + [kwargs[k] for k in ("start", "stop", "step") if k in kwargs]
    if len(vals) == 1:
        start, stop, step = 0.0, vals[0], 1.0
    else:
        start, stop = vals[0], vals[1]
        step = vals[2] if len(vals) > 2 else 1.0
    return max(0.0, math.ceil((float(stop) - float(start)) / float(step))) if step else 0.0


def _like_size(prototype, *args, shape=None, **kwargs):
    return _shape_size(shape) if shape is not None else float(np.size(prototype))


def _operand_size(*args, **kwargs):
    return float(max((np.size(a) for a in args if not isinstance(a, str)), default=0))


def _build_numpy() -> _Namespace:
    members = {name: getattr(np, name) for name in NUMPY_NAMES if name != "linalg" and hasattr(np, name)}
    for name in ("zeros", "ones", "empty", "full"):
        members[name] = _sized(getattr(np, name), _shape_size)
    members["arange"] = _sized(np.arange, _arange_size)
    members["linspace"] = _sized(np.linspace, lambda start, stop, num=50, *a, **k: float(num))
    members["eye"] = _sized(np.eye, lambda n, m=None, *a, **k: float(n) * float(n if m is None else m))
    members["identity"] = _sized(np.identity, lambda n, *a, **k: float(n) ** 2)
    members["broadcast_to"] = _sized(np.broadcast_to, lambda array, shape, *a, **k: _shape_size(shape))
    for name in ("zeros_like", "ones_like", "full_like", "empty_like"):
        members[name] = _sized(getattr(np, name), _like_size)
    members["diag"] = _sized(np.diag, lambda v, k=0: (np.size(v) + abs(k)) ** 2 if np.ndim(v) == 1 else np.size(v),
                             MAX_OPERAND)
    members["outer"] = _sized(np.outer, lambda a, b, *x, **k: float(np.size(a)) * np.size(b), MAX_OPERAND)
    for name in ("dot", "vdot", "inner", "matmul", "einsum", "cross"):  # O(n^3) work on big operands
        members[name] = _sized(getattr(np, name), _operand_size, MAX_OPERAND, "work on")
    linalg = {n: _sized(getattr(np.linalg, n), _operand_size, MAX_OPERAND, "work on") for n in LINALG_NAMES}
    members["linalg"] = _Namespace("np.linalg", linalg)
    return _Namespace("np", members)


_NP = _build_numpy()
_MATH = _Namespace("math", {name: getattr(math, name) for name in MATH_NAMES if hasattr(math, name)})


def _guarded_getattr(obj, name, *default):
    if type(name) is not str or name.startswith("_"):
        raise AttributeError(f"attribute {name!r} is not allowed")
    if type(obj) is _Namespace:
        return getattr(obj, name, *default)
    allowed = _OBS_FIELDS.get(type(obj), _GENERIC_ATTRIBUTES)
    if name not in allowed:
        raise AttributeError(f"attribute {name!r} of {type(obj).__name__} is not allowed in a reward file")
    return getattr(obj, name, *default)


def _guarded_getitem(obj, key):
    return obj[key]


def _guarded_write(obj):
    # item assignment into arrays, lists and dicts the file built itself (observations are copies)
    if isinstance(obj, (np.ndarray, list, dict)):
        return obj
    if isinstance(obj, (types.MappingProxyType, tuple)):
        raise TypeError("module-level constants are read-only: a reward must be a pure function of obs")
    raise TypeError(f"cannot assign into a {type(obj).__name__} in a reward file")


def _freeze(value, depth: int = 0):
    """Module-level dicts, lists and arrays become read-only after the module ran: no state across calls."""
    if depth > 20:
        return value
    if isinstance(value, dict):
        return types.MappingProxyType({k: _freeze(v, depth + 1) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v, depth + 1) for v in value)
    if isinstance(value, np.ndarray):
        value = value.copy()
        value.setflags(write=False)
    return value


_INPLACE = {
    "+=": operator.iadd, "-=": operator.isub, "*=": operator.imul, "/=": operator.itruediv, "%=": operator.imod,
    "**=": operator.ipow, "<<=": operator.ilshift, ">>=": operator.irshift, "|=": operator.ior, "^=": operator.ixor,
    "&=": operator.iand, "//=": operator.ifloordiv, "@=": operator.imatmul,
}
assert set(_INPLACE) == set(IOPERATOR_TO_STR.values())


_INPLACE["*="], _INPLACE["**="], _INPLACE["<<="] = _guarded_mul, _guarded_pow, _guarded_lshift


def _inplacevar(op, x, y):
    return _INPLACE[op](x, y)


def _apply(fn, *args, **kwargs):
    return fn(*args, **kwargs)


class _Budget(threading.local):
    deadline = math.inf  # per thread: thread_time() is per thread


TICKS_PER_CLOCK_READ = 64  # a loop is checked every 64 iterations: reading the CPU clock costs more than a tick


def _make_tick(budget: _Budget):
    clock = _clock
    count = [0]

    def _tick_():
        count[0] += 1
        if count[0] >= TICKS_PER_CLOCK_READ:
            count[0] = 0
            if clock() > budget.deadline:
                raise RewardTimeout()
        return True
    return _tick_


def _sandbox_globals(budget: _Budget) -> dict[str, Any]:
    return {
        "__builtins__": dict(_BUILTINS), "__name__": "reward_file",
        "_getattr_": _guarded_getattr, "_getitem_": _guarded_getitem, "_write_": _guarded_write,
        "_getiter_": iter, "_iter_unpack_sequence_": guarded_iter_unpack_sequence,
        "_unpack_sequence_": guarded_unpack_sequence, "_inplacevar_": _inplacevar, "_apply_": _apply,
        "_mul_": _guarded_mul, "_pow_": _guarded_pow, "_lshift_": _guarded_lshift,
        "_tick_": _make_tick(budget), "np": _NP, "math": _MATH,
    }


# --- static checks -------------------------------------------------------------------------------------


def _tick_call(node: ast.AST) -> ast.Call:
    call = ast.Call(func=ast.Name("_tick_", ast.Load()), args=[], keywords=[])
    return ast.copy_location(call, node)


class _SandboxPolicy(RestrictingNodeTransformer):
    """RestrictedPython's policy plus a CPU-time `_tick_()` in every loop, function, lambda and comprehension."""

    def visit_For(self, node):
        node = super().visit_For(node)
        node.body.insert(0, ast.copy_location(ast.Expr(_tick_call(node)), node))
        return node

    def visit_While(self, node):
        node = super().visit_While(node)
        node.body.insert(0, ast.copy_location(ast.Expr(_tick_call(node)), node))
        return node

    def visit_FunctionDef(self, node):
        node = super().visit_FunctionDef(node)
        first = node.body[0]  # a timeout inside a recursion then names the body's first line
        node.body.insert(0, ast.copy_location(ast.Expr(_tick_call(first)), first))
        return node

    def visit_Lambda(self, node):
        node = super().visit_Lambda(node)
        node.body = ast.copy_location(ast.BoolOp(op=ast.And(), values=[_tick_call(node), node.body]), node.body)
        return node

    def visit_comprehension(self, node):
        node = super().visit_comprehension(node)
        node.ifs.append(_tick_call(node.iter))
        return node

    _GUARDED_OPS = {ast.Mult: "_mul_", ast.Pow: "_pow_", ast.LShift: "_lshift_"}

    def visit_BinOp(self, node):
        node = super().visit_BinOp(node)
        guard = self._GUARDED_OPS.get(type(node.op))
        if guard is None:
            return node
        call = ast.Call(func=ast.Name(guard, ast.Load()), args=[node.left, node.right], keywords=[])
        return ast.copy_location(call, node)

    def visit_Module(self, node):
        node = super().visit_Module(node)
        return ast.fix_missing_locations(node)


class _StripAnnotations(ast.NodeTransformer):
    """Annotations are allowed and ignored: they are removed before anything runs (never evaluated)."""

    def _strip_args(self, node):
        a = node.args
        for arg in a.posonlyargs + a.args + a.kwonlyargs + [x for x in (a.vararg, a.kwarg) if x]:
            arg.annotation = None

    def visit_FunctionDef(self, node):
        self._strip_args(node)
        node.returns = None
        return self.generic_visit(node)

    def visit_AnnAssign(self, node):
        if node.value is None:
            return ast.copy_location(ast.Pass(), node)
        return self.generic_visit(ast.copy_location(ast.Assign(targets=[node.target], value=node.value), node))


def _bound_names(tree: ast.AST) -> set[str]:
    bound: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and isinstance(node.ctx, (ast.Store, ast.Del)):
            bound.add(node.id)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            bound.add(node.name)
        elif isinstance(node, ast.arg):
            bound.add(node.arg)
        elif isinstance(node, ast.ExceptHandler) and node.name:
            bound.add(node.name)
    return bound


class _Checker(ast.NodeVisitor):
    """Our whitelist pass; records every problem, the caller reports the first."""

    def __init__(self, bound: set[str]):
        self.bound = bound
        self.problems: list[tuple[int, int, int, str, str]] = []

    def add(self, node, rule, message):
        self.problems.append((getattr(node, "lineno", 0) or 0, getattr(node, "col_offset", 0) or 0,
                              getattr(node, "end_col_offset", 0) or 0, rule, message))

    def visit_Import(self, node):
        self.add(node, "no-import", _FORBIDDEN_WHY["no-import"])

    visit_ImportFrom = visit_Import

    def visit_ClassDef(self, node):
        self.add(node, "no-class", "class definitions are not allowed; use functions and dicts")
        self.generic_visit(node)

    def visit_Global(self, node):
        self.add(node, "no-global", "global/nonlocal state is not allowed: a reward must depend only on `obs`")

    visit_Nonlocal = visit_Global

    def visit_Try(self, node):
        if node.finalbody:
            self.add(node.finalbody[0], "no-finally", "`finally:` is not allowed (it could swallow the time limit)")
        self.generic_visit(node)

    def visit_ExceptHandler(self, node):
        if node.type is None:
            self.add(node, "no-bare-except", "a bare `except:` is not allowed; name the exception, e.g. "
                                             "`except ZeroDivisionError:`")
        self.generic_visit(node)

    def visit_AugAssign(self, node):
        if isinstance(node.target, ast.Subscript):
            self.add(node, "no-augmented-item-assignment", "`x[i] += v` is not allowed (RestrictedPython cannot "
                                                           "guard it); write `x[i] = x[i] + v`")
        self.generic_visit(node)

    def _check_identifier(self, node, name: str, what: str) -> bool:
        if name in _FORBIDDEN:
            rule = _FORBIDDEN[name]
            self.add(node, rule, f"`{name}` is not allowed: {_FORBIDDEN_WHY[rule]}")
            return False
        if name.startswith("__"):
            self.add(node, "no-dunder", f"the {what} `{name}` is not allowed (dunder names reach the interpreter's "
                                        "internals)")
            return False
        if name.startswith("_") and name != "_":
            self.add(node, "no-private", f"the {what} `{name}` is not allowed (names starting with `_` are reserved "
                                         "for the sandbox)")
            return False
        return True

    def visit_Name(self, node):
        if self._check_identifier(node, node.id, "name") and isinstance(node.ctx, ast.Load) \
                and node.id not in PROVIDED_NAMES and node.id not in self.bound:
            self.add(node, "unknown-name", f"the name `{node.id}` is not defined in the file and not provided by "
                                           "the loader (provided: np, math and the builtins "
                                           f"{', '.join(sorted(_BUILTINS))})")

    def visit_FunctionDef(self, node):
        self._check_identifier(node, node.name, "function name")
        self.generic_visit(node)

    def visit_arg(self, node):
        self._check_identifier(node, node.arg, "argument name")

    def visit_Attribute(self, node):
        attr = node.attr
        if self._check_identifier(node, attr, "attribute"):
            if not isinstance(node.ctx, ast.Load):
                self.add(node, "no-attribute-assignment", f"assigning or deleting the attribute `{attr}` is not "
                                                          "allowed; build new arrays or dicts instead")
            else:
                base = node.value
                if isinstance(base, ast.Name) and base.id == "np":
                    self._member(node, "np", attr, NUMPY_NAMES, "numpy-attribute")
                elif (isinstance(base, ast.Attribute) and base.attr == "linalg" and isinstance(base.value, ast.Name)
                      and base.value.id == "np"):
                    self._member(node, "np.linalg", attr, LINALG_NAMES, "numpy-attribute")
                elif isinstance(base, ast.Name) and base.id == "math":
                    self._member(node, "math", attr, MATH_NAMES, "math-attribute")
                elif attr not in VALUE_ATTRIBUTES | OBS_FIELD_NAMES | NUMPY_NAMES | LINALG_NAMES | MATH_NAMES:
                    self.add(node, "attribute-not-allowed",
                             f"the attribute `.{attr}` is not allowed: only observation fields and whitelisted "
                             "array/dict methods can be read" + _suggest(attr, VALUE_ATTRIBUTES | OBS_FIELD_NAMES))
        self.generic_visit(node)

    def _member(self, node, owner, attr, allowed, rule):
        if attr not in allowed:
            self.add(node, rule, f"`{owner}.{attr}` is not allowed: {owner} members are whitelisted (maths, "
                                 "reductions, array constructors; no file, code or system access)"
                                 + _suggest(attr, allowed))


def _suggest(name: str, options) -> str:
    close = difflib.get_close_matches(name, sorted(options), n=3)
    return f"; did you mean {', '.join(close)}?" if close else ""


def _rejected(filename: str, line: int | None, rule: str, message: str) -> RewardRejected:
    return RewardRejected(message, line=line, rule=rule, filename=filename)


def _compile(source: str, filename: str):
    """All static checks; returns (code object, line of `def compute_reward`). Raises RewardRejected."""
    if not isinstance(source, str):
        raise _rejected(filename, None, "not-text", f"a reward file must be text, got {type(source).__name__}")
    if len(source) > MAX_SOURCE_CHARS:
        raise _rejected(filename, None, "too-large", f"the file has {len(source)} characters; at most "
                                                     f"{MAX_SOURCE_CHARS} are allowed")
    try:
        tree = ast.parse(source, filename, "exec")
    except SyntaxError as err:
        text = f": {err.text.strip()!r}" if err.text and err.text.strip() else ""
        raise _rejected(filename, err.lineno, "syntax-error", f"syntax error, {err.msg}{text}") from None
    except (ValueError, RecursionError, MemoryError) as err:
        raise _rejected(filename, None, "syntax-error", f"cannot parse the file: {err}") from None
    try:
        tree = _StripAnnotations().visit(tree)
        checker = _Checker(_bound_names(tree))
        checker.visit(tree)
    except RecursionError:
        raise _rejected(filename, None, "too-complex", "the file is nested too deeply") from None
    if checker.problems:
        line, _, _, rule, message = min(checker.problems, key=lambda p: p[:3])  # first in source order, innermost
        raise _rejected(filename, line or None, rule, message)
    defs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "compute_reward"]
    if not defs:
        raise _rejected(filename, None, "missing-compute-reward",
                        "no module-level `def compute_reward(obs):` found; it must return (reward, components)")
    fn = defs[-1]
    a = fn.args
    positional = a.posonlyargs + a.args
    required = len(positional) - len(a.defaults)
    required_kw = [k.arg for k, d in zip(a.kwonlyargs, a.kw_defaults) if d is None]
    if not (required <= 1 and (positional or a.vararg)) or required_kw:
        names = [x.arg for x in positional] + ([f"*{a.vararg.arg}"] if a.vararg else []) + [k.arg for k in a.kwonlyargs]
        raise _rejected(filename, fn.lineno, "signature",
                        f"compute_reward must take exactly one argument (obs), it takes ({', '.join(names)})")
    try:
        result = compile_restricted_exec(tree, filename, policy=_SandboxPolicy)
    except (RecursionError, MemoryError):
        raise _rejected(filename, None, "too-complex", "the file is nested too deeply") from None
    except SyntaxError as err:
        raise _rejected(filename, err.lineno, "syntax-error", f"syntax error, {err.msg}") from None
    if result.errors:
        first = result.errors[0]
        head, _, message = first.partition(":")
        line = None
        if head.startswith("Line ") and head[5:].strip().isdigit():
            line = int(head[5:].strip())
        else:
            message = first
        raise _rejected(filename, line, "restricted-python", message.strip())
    return result.code, fn.lineno


def check_source(source: str, filename: str = "reward.py") -> None:
    """Static checks only (nothing of the file runs); raises RewardRejected on the first problem."""
    _compile(source, filename)


# --- running -------------------------------------------------------------------------------------------


def _error_line(exc: BaseException, filename: str) -> int | None:
    line = None
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == filename:
            line = tb.tb_lineno
        tb = tb.tb_next
    return line


def _numeric(value):
    a = value if type(value) is np.ndarray else np.asarray(value)
    if a.dtype.kind not in "biuf":
        raise TypeError(f"dtype {a.dtype} is not a real number type")
    return a


def _check_output(out, n: int, line: int | None):
    """(reward (n,) float64, {name: (n,) float64}) from what compute_reward returned, or raise _Problem."""
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise _Problem(f"compute_reward must return a tuple (reward, components), got {type(out).__name__}", line,
                       "return-type")
    reward, components = out
    if not isinstance(components, dict):
        raise _Problem(f"components must be a dict of name -> array, got {type(components).__name__}", line,
                       "return-type")
    try:
        r = _numeric(reward)
    except (TypeError, ValueError) as err:
        raise _Problem(f"the reward must be a float array of shape ({n},), got {type(reward).__name__} ({err})",
                       line, "reward-shape") from None
    if r.shape != (n,):
        raise _Problem(f"the reward has shape {r.shape}; it must be ({n},), one value per agent", line, "reward-shape")
    rows = np.empty((1 + len(components), n))  # one block: a single finiteness check, rows returned as views
    rows[0] = r
    names = list(components)
    for i, name in enumerate(names, 1):
        if type(name) is not str or not name:
            raise _Problem(f"component names must be non-empty strings, got {name!r}", line, "return-type")
        try:
            value = _numeric(components[name])
            if value.ndim > 1:
                raise ValueError(f"it has shape {value.shape}")
            rows[i] = value
        except (TypeError, ValueError) as err:
            raise _Problem(f"component {name!r} must be a number or an array broadcastable to ({n},) ({err})", line,
                           "component-shape") from None
    if not np.isfinite(rows).all():
        bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))[0]
        what = "the reward" if bad == 0 else f"component {names[bad - 1]!r}"
        raise _Problem(f"{what} is not finite: {rows[bad].tolist()}", line, "non-finite")
    return rows[0], {name: rows[i] for i, name in enumerate(names, 1)}


def _edge_observations(n: int) -> list[tuple[str, RewardObs]]:
    """Corner cases training will reach: nothing nearby, at rest on the goal, in contact."""
    rep = dataclasses.replace
    base = sample_reward_obs(n, 0)
    o, ev, ag, pr = base.obstacles, base.events, base.agent, base.previous
    false, true = np.zeros(n, bool), np.ones(n, bool)
    empty = rep(base, obstacles=rep(o, mask=np.zeros_like(o.mask), distance=np.full_like(o.distance, 10.0)),
                events=rep(ev, collision=false, team_collided=false, hazard=false,
                           min_obstacle_distance=np.full(n, np.inf), min_teammate_distance=np.full(n, 5.0)))
    zeros2 = np.zeros((n, 2))
    at_goal = rep(base, agent=rep(ag, goal=zeros2, goal_distance=np.zeros(n), speed=np.zeros(n),
                                  heading=np.zeros(n), velocity=zeros2),
                  previous=rep(pr, goal_distance=np.zeros(n), velocity=zeros2, speed=np.zeros(n)),
                  formation=rep(base.formation, error=np.zeros(n)),
                  events=rep(ev, collision=false, team_collided=false, reached=true, all_reached=true))
    dist = o.distance.copy()
    dist[:, 0] = -0.05  # footprints overlap: gaps are negative
    contact = rep(base, obstacles=rep(o, distance=dist, mask=np.ones_like(o.mask)),
                  events=rep(ev, collision=true, team_collided=true, hazard=true,
                             min_obstacle_distance=np.full(n, -0.05), min_teammate_distance=np.full(n, 0.0)))
    return [("with no obstacle in range (min_obstacle_distance = inf)", empty),
            ("at rest on the goal (goal_distance = 0, speed = 0)", at_goal),
            ("in contact (collision, min_obstacle_distance = -0.05, min_teammate_distance = 0)", contact)]


def _stack_obs(a: RewardObs, b: RewardObs) -> RewardObs:
    """Two observations as one with 2N agents; `step` becomes a per-agent array."""
    parts = {}
    for name in ("agent", "formation", "obstacles", "events", "previous"):
        ga, gb = getattr(a, name), getattr(b, name)
        parts[name] = type(ga)(**{k: np.concatenate([v, getattr(gb, k)]) for k, v in vars(ga).items()})
    na, nb = len(a.agent.speed), len(b.agent.speed)
    return RewardObs(**parts, dt=a.dt, max_speed=a.max_speed, goal_tolerance=a.goal_tolerance,
                     hazard_distance=a.hazard_distance,
                     step=np.concatenate([np.full(na, a.step), np.full(nb, b.step)]))


class RewardFunction:
    """A validated, sandboxed reward: ``r, components = fn(obs)``.

    Each call runs under a CPU-time budget (``call_limit_s``); a call that raises, overruns or returns a
    wrong shape or a non-finite value raises `RewardError` (one clear message, line and rule) instead of
    anything the file chose. Picklable: the state is the source, which is recompiled (static checks and
    definition, no sample run) on unpickling.
    """

    def __init__(self, source: str, filename: str = "reward.py", *, path: str | None = None, n_agents: int = 3,
                 time_limit_s: float = 0.05, _validate: bool = True):
        if not time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0, got {time_limit_s}")
        self.source, self.filename, self.path = source, filename, path
        self.n_agents, self.time_limit_s = int(n_agents), float(time_limit_s)
        self.call_limit_s = max(HARD_LIMIT_FACTOR * self.time_limit_s, HARD_LIMIT_MIN_S)
        self.component_names: list[str] = []
        self._define()
        if _validate:
            self._validate()

    # -- building --------------------------------------------------------------------------------------
    def _define(self):
        code, self._def_line = _compile(self.source, self.filename)
        self._budget = _Budget()
        namespace = _sandbox_globals(self._budget)
        self._budget.deadline = _clock() + self.call_limit_s
        try:
            exec(code, namespace)
        except RewardTimeout as err:
            raise _rejected(self.filename, _error_line(err, self.filename), "time-limit",
                            f"the module-level code did not finish within {self.call_limit_s:.3g} s of CPU") from None
        except Exception as err:
            raise _rejected(self.filename, _error_line(err, self.filename), "runtime-error",
                            f"the module-level code raised {type(err).__name__}: {err}") from None
        finally:
            self._budget.deadline = math.inf
        for key, value in list(namespace.items()):
            if not key.startswith("_"):
                namespace[key] = _freeze(value)
        fn = namespace.get("compute_reward")
        if not isinstance(fn, types.FunctionType):
            raise _rejected(self.filename, self._def_line, "missing-compute-reward",
                            f"`compute_reward` is a {type(fn).__name__} after the module ran, not a function")
        self._fn = fn
        self.per_agent = namespace.get("PER_AGENT", False) is True

    def _validate(self):
        n = self.n_agents
        samples = [(f"sample observation {seed}", sample_reward_obs(n, seed)) for seed in range(N_SAMPLE_SEEDS)]
        samples += _edge_observations(n)
        total = 0.0
        for label, obs in samples:
            start = _clock()
            try:
                r, comps = self._call(obs)
            except _Problem as p:
                raise _rejected(self.filename, p.line, p.rule, f"{p.message} ({label})") from None
            total += _clock() - start
            if not self.component_names:
                self.component_names = list(comps)
        if self.per_agent:
            self._check_per_agent(samples)
        mean = total / len(samples)
        if mean > self.time_limit_s:
            raise _rejected(self.filename, self._def_line, "time-limit",
                            f"compute_reward took {1e3 * mean:.1f} ms of CPU per call on average over {len(samples)} "
                            f"sample observations; the limit is {1e3 * self.time_limit_s:.0f} ms")

    def _check_per_agent(self, samples):
        """PER_AGENT = True lets the task evaluate all environments' agents in one call; verify the promise.

        Two sample observations are stacked along the agent axis (their `step` becomes a per-agent array);
        the stacked call must give exactly the rows of the separate calls.
        """
        for (la, a), (lb, b) in zip(samples[:-1], samples[1:]):
            try:
                r, comps = self._call(_stack_obs(a, b))
            except _Problem as p:
                raise _rejected(self.filename, p.line, "per-agent",
                                f"PER_AGENT = True, but compute_reward failed on two observations stacked along "
                                f"the agent axis: {p.message}. Remove PER_AGENT or make every agent's reward "
                                f"depend only on its own rows of obs") from None
            ra, ca = self._call(a)
            rb, cb = self._call(b)
            same = np.allclose(r, np.concatenate([ra, rb]), equal_nan=True) and set(comps) == set(ca) and all(
                np.allclose(comps[k], np.concatenate([ca[k], cb[k]]), equal_nan=True) for k in ca)
            if not same:
                raise _rejected(self.filename, self._def_line, "per-agent",
                                f"PER_AGENT = True, but stacking {la} and {lb} along the agent axis changed the "
                                f"rewards: some agent's reward depends on other agents' rows (a team-wide max, "
                                f"mean or any). Remove PER_AGENT or compute team quantities from the per-agent "
                                f"team fields (e.g. obs.events.team_collided)")

    # -- calling ---------------------------------------------------------------------------------------
    def _call(self, obs):
        n = int(np.shape(obs.agent.goal_distance)[0])
        budget = self._budget
        budget.deadline = _clock() + self.call_limit_s
        try:
            with np.errstate(all="ignore"):
                out = self._fn(obs)
        except RewardTimeout as err:
            raise _Problem(f"compute_reward did not return within {self.call_limit_s:.3g} s of CPU (an endless "
                           "loop?) and was interrupted here", _error_line(err, self.filename), "time-limit") from None
        except Exception as err:
            raise _Problem(f"compute_reward raised {type(err).__name__}: {err}", _error_line(err, self.filename),
                           "runtime-error") from None
        finally:
            budget.deadline = math.inf
        return _check_output(out, n, self._def_line)

    def __call__(self, obs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Per-agent reward (N,) and its named components, each (N,)."""
        try:
            return self._call(obs)
        except _Problem as p:
            raise RewardError(p.message, line=p.line, rule=p.rule, filename=self.filename) from None

    # -- pickling --------------------------------------------------------------------------------------
    def __getstate__(self):
        return {"source": self.source, "filename": self.filename, "path": self.path, "n_agents": self.n_agents,
                "time_limit_s": self.time_limit_s, "call_limit_s": self.call_limit_s,
                "component_names": list(self.component_names)}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._define()

    def __repr__(self):
        where = self.path or self.filename
        return f"RewardFunction({where!r}, components={self.component_names})"


def compile_reward(source: str, filename: str = "reward.py", *, n_agents: int = 3,
                   time_limit_s: float = 0.05) -> RewardFunction:
    """Static checks, restricted compile, definition, then sample runs; raises RewardRejected."""
    return RewardFunction(source, filename, n_agents=n_agents, time_limit_s=time_limit_s)


def load_reward(path, *, n_agents: int = 3, time_limit_s: float = 0.05) -> RewardFunction:
    """A reward from a directory holding reward.py, or from the .py file itself."""
    p = Path(path)
    file = p / "reward.py" if p.is_dir() else p
    if not file.is_file():
        raise FileNotFoundError(f"no reward file at {file} (expected a directory holding reward.py, or a .py file)")
    source = file.read_text(encoding="utf-8")
    fn = RewardFunction(source, str(file), path=str(file), n_agents=n_agents, time_limit_s=time_limit_s)
    return fn


# --- the weight template -------------------------------------------------------------------------------


def _weights_node(tree: ast.Module, filename: str) -> ast.Dict:
    for node in tree.body:
        if (isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)
                and node.targets[0].id == "WEIGHTS" and isinstance(node.value, ast.Dict)):
            if not all(isinstance(k, ast.Constant) and isinstance(k.value, str) for k in node.value.keys):
                raise ValueError(f"{filename}: WEIGHTS keys must be string literals")
            return node.value
    raise ValueError(f"{filename}: no module-level `WEIGHTS = {{...}}` dict literal")


def template_weights(source: str | None = None) -> dict[str, float]:
    """The WEIGHTS dict of the template (or of `source`), read with ast (nothing runs)."""
    source = TEMPLATE_PATH.read_text(encoding="utf-8") if source is None else source
    node = _weights_node(ast.parse(source), "template")
    return {k.value: float(ast.literal_eval(v)) for k, v in zip(node.keys, node.values)}


def render_template(weights: dict[str, float], source: str | None = None) -> str:
    """rewards/template/reward.py (or `source`) with the given WEIGHTS values; other keys keep theirs.

    Rewrites the value literals of the WEIGHTS dict in place (positions from ast, comments kept);
    unknown keys and non-finite or non-numeric values raise ValueError.
    """
    source = TEMPLATE_PATH.read_text(encoding="utf-8") if source is None else source
    node = _weights_node(ast.parse(source), "template")
    slots = {k.value: v for k, v in zip(node.keys, node.values)}
    unknown = sorted(set(weights) - set(slots))
    if unknown:
        raise ValueError(f"unknown weight(s) {unknown}; the template has {sorted(slots)}")
    data = source.encode("utf-8")
    starts = [0]
    for line in source.encode("utf-8").splitlines(keepends=True):
        starts.append(starts[-1] + len(line))
    edits = []
    for name, value in weights.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not math.isfinite(float(value)):
            raise ValueError(f"weight {name!r} must be a finite number, got {value!r}")
        v = slots[name]
        begin = starts[v.lineno - 1] + v.col_offset
        end = starts[v.end_lineno - 1] + v.end_col_offset
        edits.append((begin, end, repr(float(value)).encode()))
    for begin, end, text in sorted(edits, reverse=True):
        data = data[:begin] + text + data[end:]
    out = data.decode("utf-8")
    check_source(out, "template/reward.py")
    return out
