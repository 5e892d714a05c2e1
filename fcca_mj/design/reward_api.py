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
   NaN/inf, an exception, or a mean call time over ``time_limit_s``. This first run happens in a
   forked child process with memory, CPU and wall-clock limits (`fcca_mj.design.reward_isolation`), so a
   crash, a hang inside one C call or a memory bomb becomes a refusal, not the caller's death.

Every call is bounded: the ``_tick_`` deadline, a SIGPROF timer in the main thread, and size and work
caps (`RewardLimit`) on every whitelisted operation whose cost is not bounded by its inputs.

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
import re
import signal
import sys
import threading
import time
import types
from typing import Any

import numpy as np
from RestrictedPython import compile_restricted_exec
from RestrictedPython.Guards import guarded_iter_unpack_sequence, guarded_unpack_sequence
from RestrictedPython.transformer import IOPERATOR_TO_STR, RestrictingNodeTransformer

from fcca_mj import REWARDS, shipped
from fcca_mj.design.reward_isolation import MEMORY_LIMIT_BYTES, validate_isolated
from fcca_mj.task.observe import OBS_CLASSES, RewardObs, sample_reward_obs

__all__ = [
    "RewardRejected", "RewardError", "RewardFunction", "check_source", "compile_reward", "load_reward",
    "render_template", "template_weights", "TEMPLATE_PATH", "NUMPY_NAMES", "LINALG_NAMES", "MATH_NAMES",
    "BUILTIN_NAMES", "allowed_names",
]

TEMPLATE_PATH = REWARDS / "template" / "reward.py"
MAX_SOURCE_CHARS = 100_000
# Size and work limits. A single C call cannot be interrupted by the time limit, so every whitelisted
# operation whose work or result is not bounded by its inputs is checked before it runs (`RewardLimit`).
MAX_ARRAY_ELEMENTS = 10_000  # arrays built from a shape: np.zeros/ones/full/empty/arange/linspace/eye/identity/broadcast_to
MAX_RESULT = 1_000_000  # elements of an array built from others: broadcasting (operators, ufuncs, indexing), outer, diag
MAX_OPERAND = MAX_RESULT  # (old name)
MAX_INPUT = 4 * MAX_RESULT  # elements all arguments of one numpy call hold together (np.concatenate of many arrays, ...)
MAX_WORK = 100_000_000  # multiply-adds of dot/matmul/einsum, bounded by the product of the operand sizes
MAX_FACTORIZATION = 10_000_000  # np.linalg factorizations: elements x matrix dimension (a 100 x 100 matrix: 1e6)
MAX_SEQUENCE = 100_000  # cap on `[0] * n`, `"a" * n`, `l + l`, list.extend and range()
MAX_INT_BITS = 10_000  # cap on the result of int ** int, int * int, int << int and math.prod of ints
N_SAMPLE_SEEDS = 6
N_SAMPLE_CALLS = (N_SAMPLE_SEEDS + 3) * 4  # at most, PER_AGENT check included (bounds the validation's CPU)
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


class RewardLimit(BaseException):
    """A sandbox size or work limit, raised before the operation runs (rule ``size-limit``).

    A BaseException for the same reason as `RewardTimeout`: the file cannot catch it and go on.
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
        raise RewardLimit(f"range() of {len(r)} elements; at most {MAX_SEQUENCE} are allowed in a reward file")
    return r


# Single C-level operations cannot be interrupted by the deadline; these guard the ones that can take
# minutes or exhaust memory from a one-line expression. The policy routes the binary operators, single
# comparisons and subscripts through them; each has a fast path for the small operands rewards use.
_SEQUENCES = (str, bytes, list, tuple)
_INTS = (int, np.integer)


def _check_broadcast(a, b, what: str) -> None:
    """Two operands broadcast against each other (a[:, None] - b[None, :]) into at most MAX_RESULT elements."""
    if type(a) is np.ndarray and type(b) is np.ndarray:  # the common case, kept cheap
        if a.size * b.size > MAX_RESULT:
            _check_result_size([a.shape, b.shape], what)
    elif isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):  # array * scalar needs no check
        if type(a) is np.ndarray or type(b) is np.ndarray:
            _check_operands([a, b], what)


def _check_operands(values, what: str) -> None:
    """The broadcast result of arrays and nested lists (numpy turns a list operand into an array)."""
    count, product = 0, 1
    for v in values:  # a plain loop: this runs on every ufunc call
        if type(v) is np.ndarray:
            count, product = count + 1, product * v.size
        elif isinstance(v, (list, tuple)):
            count, product = count + 1, product * _elements(v)
    if count > 1 and product > MAX_RESULT:
        try:
            shapes = [np.shape(v) for v in values if type(v) is np.ndarray or isinstance(v, (list, tuple))]
        except ValueError:  # ragged: numpy refuses it itself
            return
        _check_result_size(shapes, what)


def _check_result_size(shapes, what: str) -> None:
    try:
        n = math.prod(np.broadcast_shapes(*shapes))
    except ValueError:
        return  # they do not broadcast: numpy raises its own error
    if n > MAX_RESULT:
        raise RewardLimit(f"{what} would build {n} elements by broadcasting; at most {MAX_RESULT} are allowed")


def _check_int_bits(bits: int, what: str) -> None:
    if bits > MAX_INT_BITS:
        raise RewardLimit(f"{what} of about {bits} bits; at most {MAX_INT_BITS} are allowed (use floats)")


def _guarded_mul(a, b):
    seq, k = (a, b) if isinstance(a, _SEQUENCES) else (b, a)
    if isinstance(seq, _SEQUENCES) and isinstance(k, _INTS):
        if len(seq) * int(k) > MAX_SEQUENCE:
            raise RewardLimit(f"repeating a sequence to {len(seq) * int(k)} elements; at most {MAX_SEQUENCE} are "
                              "allowed")
    elif type(a) is int and type(b) is int:  # x = x * x doubles the digits each time
        _check_int_bits(a.bit_length() + b.bit_length(), "an integer product")
    else:
        _check_broadcast(a, b, "`*`")
    return a * b


def _guarded_add(a, b):
    if isinstance(a, _SEQUENCES) and isinstance(b, _SEQUENCES):  # l = l + l doubles the length each time
        if len(a) + len(b) > MAX_SEQUENCE:
            raise RewardLimit(f"concatenating sequences to {len(a) + len(b)} elements; at most {MAX_SEQUENCE} "
                              "are allowed")
    else:
        _check_broadcast(a, b, "`+`")
    return a + b


def _guarded_mod(a, b):
    if isinstance(a, (str, bytes)):  # "%0999999999d" % 1 builds a gigabyte
        raise RewardLimit("`%` string formatting is not available in a reward file (nothing is printed)")
    _check_broadcast(a, b, "`%`")
    return a % b


def _guarded_matmul(a, b):
    n = float(np.size(a)) * float(np.size(b))
    if n > MAX_WORK:
        raise RewardLimit(f"`@` on operands of {np.size(a)} and {np.size(b)} elements; at most {MAX_WORK} "
                          "elements multiplied together are allowed")
    return a @ b


def _broadcasting(op, symbol: str):
    def guarded(a, b):
        _check_broadcast(a, b, f"`{symbol}`")
        return op(a, b)
    return guarded


def _guarded_pow(a, b, *mod):
    if isinstance(a, _INTS) and isinstance(b, _INTS) and not mod and b > 0 and abs(int(a)) > 1:
        _check_int_bits(math.ceil(int(b) * math.log2(abs(int(a)))), "an integer power")
    _check_broadcast(a, b, "`**`")
    return pow(a, b, *mod)


def _guarded_lshift(a, b):
    if isinstance(a, _INTS) and isinstance(b, _INTS):
        _check_int_bits(int(b) + int(a).bit_length(), "an integer shift")
    _check_broadcast(a, b, "`<<`")
    return a << b


def _guarded_round(number, ndigits=None):
    if ndigits is not None and isinstance(ndigits, _INTS) and abs(int(ndigits)) > 400:  # round(5, -10**8): 10**1e8
        raise RewardLimit(f"round() to {ndigits} digits; at most 400 are allowed")
    return round(number, ndigits) if ndigits is not None else round(number)


_BINOPS = {
    ast.Add: ("_add_", _guarded_add), ast.Mult: ("_mul_", _guarded_mul), ast.Pow: ("_pow_", _guarded_pow),
    ast.LShift: ("_lshift_", _guarded_lshift), ast.Mod: ("_mod_", _guarded_mod),
    ast.MatMult: ("_matmul_", _guarded_matmul),
    ast.Sub: ("_sub_", _broadcasting(operator.sub, "-")), ast.Div: ("_div_", _broadcasting(operator.truediv, "/")),
    ast.FloorDiv: ("_floordiv_", _broadcasting(operator.floordiv, "//")),
    ast.BitAnd: ("_and_", _broadcasting(operator.and_, "&")), ast.BitOr: ("_or_", _broadcasting(operator.or_, "|")),
    ast.BitXor: ("_xor_", _broadcasting(operator.xor, "^")),
    ast.RShift: ("_rshift_", _broadcasting(operator.rshift, ">>")),
}
_COMPARES = {
    ast.Lt: ("_lt_", _broadcasting(operator.lt, "<")), ast.LtE: ("_le_", _broadcasting(operator.le, "<=")),
    ast.Gt: ("_gt_", _broadcasting(operator.gt, ">")), ast.GtE: ("_ge_", _broadcasting(operator.ge, ">=")),
    ast.Eq: ("_eq_", _broadcasting(operator.eq, "==")), ast.NotEq: ("_ne_", _broadcasting(operator.ne, "!=")),
}
_OPERATOR_GUARDS = {name: fn for name, fn in (*_BINOPS.values(), *_COMPARES.values())}


def _guarded_prod(iterable, *, start=1):
    values = list(iterable)
    bits = sum(v.bit_length() for v in values if type(v) is int) + (start.bit_length() if type(start) is int else 0)
    _check_int_bits(bits, "math.prod of integers")
    return math.prod(values, start=start)


_EXCEPTIONS = ("ArithmeticError", "AssertionError", "Exception", "FloatingPointError", "IndexError", "KeyError",
               "LookupError", "NotImplementedError", "OverflowError", "RuntimeError", "TypeError", "ValueError",
               "ZeroDivisionError")
_BUILTINS = {name: getattr(_py_builtins, name) for name in (
    "abs", "all", "any", "bool", "dict", "divmod", "enumerate", "filter", "float", "frozenset", "int", "isinstance",
    "len", "list", "map", "max", "min", "pow", "reversed", "round", "set", "slice", "sorted", "str", "sum", "tuple",
    "zip", *_EXCEPTIONS)}
_BUILTINS["range"] = _limited_range
_BUILTINS["pow"] = _guarded_pow
_BUILTINS["round"] = _guarded_round


def _guarded_sum(iterable, /, start=0):
    """sum() as the left fold of the guarded `+`: the builtin adds inside one C call, where neither the
    size checks (sum([l] * n, []), sum of arrays that broadcast) nor the call timer could act."""
    total = start
    for value in iterable:
        total = _guarded_add(total, value)
    return total


_BUILTINS["sum"] = _guarded_sum


def _numpy_import(name, globals=None, locals=None, fromlist=(), level=0):
    """The sandbox's `__import__`: numpy's C code imports its own modules lazily through the caller's
    builtins (the first `np.subtract.outer`, an AxisError); without an `__import__` that crashed the
    process. Only already-imported numpy modules are returned; a file cannot name `__import__` itself."""
    if level == 0 and (name == "numpy" or name.startswith("numpy.")) and name in sys.modules:
        return sys.modules[name] if fromlist else sys.modules["numpy"]
    raise ImportError(f"numpy tried to import {name!r}, which is not available in a reward file")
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


def _sized(size_of, limit: int = MAX_ARRAY_ELEMENTS, what: str = "build"):
    """A check for `_checked`: size_of(*args, **kwargs) (elements built, or work) is at most limit."""
    def check(label, *args, **kwargs):
        n = size_of(*args, **kwargs)
        if n > limit:
            raise RewardLimit(f"{label} would {what} {n:.0f} elements; at most {limit} are allowed")
    return check


def _elements(x, depth: int = 0) -> int:
    """Elements an argument holds (nested lists counted through; a scalar is 1)."""
    if type(x) is np.ndarray:
        return x.size
    if isinstance(x, (list, tuple)) and depth < 32:
        return sum(_elements(v, depth + 1) for v in x)
    if isinstance(x, (str, bytes)):  # np.array([s] * n) holds n x len(s) characters
        return max(1, len(x))
    return 1


def _check_inputs(label: str, args, kwargs) -> None:
    n = sum(_elements(a) for a in args) + sum(_elements(v) for v in kwargs.values())
    if n > MAX_INPUT:
        raise RewardLimit(f"{label} on arguments of {n} elements in all; at most {MAX_INPUT} are allowed")


def _check_not_object(label: str, out) -> None:
    # object arrays hold Python ints, whose arithmetic inside numpy no guard sees; string and void arrays
    # can be gigabytes per element
    if type(out) is np.ndarray and out.dtype.kind not in _NUMERIC_KINDS:
        raise RewardLimit(f"{label} built an array of dtype {out.dtype}; only numeric and boolean arrays are "
                          "allowed")


_NUMERIC_KINDS = "biufc"
_DTYPE_ARGUMENT = {"zeros": 1, "ones": 1, "empty": 1, "full": 2, "array": 1, "asarray": 1, "asanyarray": 1,
                   "ascontiguousarray": 1, "zeros_like": 1, "ones_like": 1, "empty_like": 1, "full_like": 2}


def _check_dtype(label: str, dtype) -> None:
    """A dtype asked for (before anything is allocated): numeric, at most 16 bytes per element."""
    if dtype is None:
        return
    try:
        dt = np.dtype(dtype)
    except TypeError:
        return  # numpy raises its own error
    if dt.kind not in _NUMERIC_KINDS or dt.itemsize > 16:
        raise RewardLimit(f"{label} with dtype {dt}; only numeric and boolean dtypes are allowed")


def _checked(fn, label: str, check=None, elementwise: bool = False, dtype_at: int | None = None):
    """fn behind the checks every numpy call gets: the total input size, the dtype asked for, the broadcast
    result size of elementwise functions, an extra `check`, and only numeric arrays out."""
    def wrapper(*args, **kwargs):
        _check_inputs(label, args, kwargs)
        _check_dtype(label, kwargs.get("dtype"))
        if dtype_at is not None and len(args) > dtype_at:
            _check_dtype(label, args[dtype_at])
        if elementwise:
            _check_elementwise(label, args)
        if check is not None:
            check(label, *args, **kwargs)
        out = fn(*args, **kwargs)
        _check_not_object(label, out)
        return out
    wrapper.__name__ = getattr(fn, "__name__", label)
    wrapper.__doc__ = getattr(fn, "__doc__", None)
    return wrapper


def _check_elementwise(label: str, args) -> None:
    _check_operands(args, label)


class _Ufunc:
    """A numpy ufunc with the size checks (also on .outer, .reduce and .accumulate); nothing else exposed."""

    __slots__ = ("_fn", "_label")

    def __init__(self, fn: np.ufunc, label: str):
        self._fn, self._label = fn, label

    def __call__(self, *args, **kwargs):
        _check_inputs(self._label, args, kwargs)
        _check_dtype(self._label, kwargs.get("dtype"))
        _check_elementwise(self._label, args)
        out = self._fn(*args, **kwargs)
        _check_not_object(self._label, out)
        return out

    def outer(self, a, b, **kwargs):
        n = float(np.size(a)) * float(np.size(b))
        if n > MAX_RESULT:
            raise RewardLimit(f"{self._label}.outer would build {n:.0f} elements; at most {MAX_RESULT} are allowed")
        return _checked(self._fn.outer, f"{self._label}.outer")(a, b, **kwargs)

    def reduce(self, *args, **kwargs):
        return _checked(self._fn.reduce, f"{self._label}.reduce")(*args, **kwargs)

    def accumulate(self, *args, **kwargs):
        return _checked(self._fn.accumulate, f"{self._label}.accumulate")(*args, **kwargs)

    def __repr__(self):
        return f"<sandboxed {self._label}>"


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


def _operand_product(*args, **kwargs):
    """An upper bound on the multiply-adds of dot/matmul/einsum: every index runs over some operand's axis."""
    return math.prod(float(np.size(a)) for a in args if not isinstance(a, str))


def _factorization_work(a, *args, **kwargs):
    """O(n^3) per n x n matrix: elements x n."""
    return float(np.size(a)) * (np.shape(a)[-1] if np.ndim(a) else 1)


def _norm_work(x, ord=None, *args, **kwargs):
    # the spectral and nuclear matrix norms run an SVD; the others are linear (the input cap bounds them)
    return _factorization_work(x) if np.ndim(x) >= 2 and ord in (2, -2, "nuc") else 0.0


def _selected_shapes(condlist, choicelist, *args, **kwargs):
    return math.prod(np.broadcast_shapes(*(np.shape(x) for x in [*condlist, *choicelist])))


def _diff_order(a, n=1, *args, **kwargs):
    return float(n)  # np.diff loops n times in Python


# numpy members whose result can exceed their inputs, or whose work grows faster than their inputs
_ELEMENTWISE = frozenset({"where", "clip", "isclose", "allclose"})


def _numpy_checks() -> dict[str, Any]:
    checks = {name: _sized(_shape_size) for name in ("zeros", "ones", "empty", "full")}
    checks |= {name: _sized(_like_size) for name in ("zeros_like", "ones_like", "full_like", "empty_like")}
    checks["arange"] = _sized(_arange_size)
    checks["linspace"] = _sized(lambda start, stop, num=50, *a, **k: float(num))
    checks["eye"] = _sized(lambda n, m=None, *a, **k: float(n) * float(n if m is None else m))
    checks["identity"] = _sized(lambda n, *a, **k: float(n) ** 2)
    checks["broadcast_to"] = _sized(lambda array, shape, *a, **k: _shape_size(shape))
    checks["broadcast_arrays"] = _sized(lambda *arrays, **k: math.prod(np.broadcast_shapes(
        *(np.shape(a) for a in arrays))), MAX_RESULT)  # views, but every later pass walks all their elements
    checks["diag"] = _sized(lambda v, k=0: (np.size(v) + abs(k)) ** 2 if np.ndim(v) == 1 else np.size(v), MAX_RESULT)
    checks["outer"] = _sized(lambda a, b, *x, **k: float(np.size(a)) * np.size(b), MAX_RESULT)
    checks["select"] = _sized(_selected_shapes, MAX_RESULT)
    checks["diff"] = _sized(_diff_order, 1000, "take differences of order")
    for name in ("dot", "vdot", "inner", "matmul", "einsum", "cross"):
        checks[name] = _sized(_operand_product, MAX_WORK, "multiply together")
    return checks


def _build_numpy() -> _Namespace:
    checks = _numpy_checks()
    members = {}
    for name in NUMPY_NAMES - {"linalg"}:
        value = getattr(np, name)
        if isinstance(value, np.ufunc):
            members[name] = _Ufunc(value, f"np.{name}")
        elif callable(value) and not isinstance(value, type):  # dtypes (np.float64) and errstate stay themselves
            members[name] = _checked(value, f"np.{name}", checks.get(name), elementwise=name in _ELEMENTWISE,
                                     dtype_at=_DTYPE_ARGUMENT.get(name))
        else:
            members[name] = value
    linalg = {}
    for name in LINALG_NAMES:
        work = _norm_work if name in ("norm", "matrix_norm") else (None if name == "vector_norm" else _factorization_work)
        linalg[name] = _checked(getattr(np.linalg, name), f"np.linalg.{name}",
                                work and _sized(work, MAX_FACTORIZATION, "factorize (elements x dimension)"))
    members["linalg"] = _Namespace("np.linalg", linalg)
    return _Namespace("np", members)


_NP = _build_numpy()
_MATH = _Namespace("math", {**{name: getattr(math, name) for name in MATH_NAMES if hasattr(math, name)},
                            "prod": _guarded_prod})


def _checked_extend(target: list):
    def extend(iterable):
        items = list(iterable)
        if len(target) + len(items) > MAX_SEQUENCE:  # l.extend(l) doubles the length each time
            raise RewardLimit(f"list.extend to {len(target) + len(items)} elements; at most {MAX_SEQUENCE} are "
                              "allowed")
        target.extend(items)
    return extend


def _checked_astype(array: np.ndarray):
    def astype(dtype, *args, **kwargs):
        _check_dtype(".astype", dtype)
        out = array.astype(dtype, *args, **kwargs)
        _check_not_object(".astype", out)
        return out
    return astype


def _checked_array_method(name: str, check):
    def guard(array: np.ndarray):
        method = getattr(array, name)

        def checked(*args, **kwargs):
            check(f".{name}", array, *args, **kwargs)
            return method(*args, **kwargs)
        return checked
    return guard


_METHOD_GUARDS = {
    (list, "extend"): _checked_extend, (np.ndarray, "astype"): _checked_astype,
    (np.ndarray, "dot"): _checked_array_method("dot", _sized(_operand_product, MAX_WORK, "multiply together")),
    (np.ndarray, "clip"): _checked_array_method("clip", lambda label, *args, **kwargs: _check_operands(
        [*args, *kwargs.values()], label)),
}


def _guarded_getattr(obj, name, *default):
    if type(name) is not str or name.startswith("_"):
        raise AttributeError(f"attribute {name!r} is not allowed")
    if type(obj) is _Namespace:
        return getattr(obj, name, *default)
    allowed = _OBS_FIELDS.get(type(obj), _GENERIC_ATTRIBUTES)
    if name not in allowed:
        raise AttributeError(f"attribute {name!r} of {type(obj).__name__} is not allowed in a reward file")
    guard = _METHOD_GUARDS.get((type(obj), name))
    if guard is not None:
        return guard(obj)
    return getattr(obj, name, *default)


def _guarded_getitem(obj, key):
    if type(obj) is np.ndarray and type(key) is tuple:  # a[i[:, None], j[None, :]] broadcasts the indices
        _check_operands(key, "indexing")
    return obj[key]


def _guarded_write(obj):
    # item assignment into arrays, lists and dicts the file built itself (observations are copies)
    if isinstance(obj, np.ndarray) and not obj.flags.writeable:
        raise TypeError("module-level arrays are read-only: a reward must be a pure function of obs (copy one "
                        "first: x = A.copy())")
    if isinstance(obj, (np.ndarray, list, dict)):
        return obj
    if isinstance(obj, (types.MappingProxyType, tuple)):
        raise TypeError("module-level constants are read-only: a reward must be a pure function of obs")
    raise TypeError(f"cannot assign into a {type(obj).__name__} in a reward file")


class _ModuleState(Exception):
    def __init__(self, what: str):
        super().__init__(what)
        self.what = what


# what a module-level name may hold once the module ran: values that cannot change, functions of the
# file, the provided namespaces and builtins; containers are frozen recursively by `_freeze`
_IMMUTABLE = (int, float, complex, bool, str, bytes, type(None), range, slice, np.generic, np.dtype, type,
              types.FunctionType, types.BuiltinFunctionType, _Namespace, _Ufunc)


def _freeze(value, depth: int = 0):
    """Module-level dicts, lists, sets, tuples and arrays become read-only after the module ran, at every
    depth; anything that can change its state (a generator, an iterator) is refused: no state across calls."""
    if depth > 20:
        raise _ModuleState("a container nested more than 20 deep")
    if isinstance(value, (dict, types.MappingProxyType)):
        return types.MappingProxyType({k: _freeze(v, depth + 1) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v, depth + 1) for v in value)
    if isinstance(value, (set, frozenset)):
        return frozenset(_freeze(v, depth + 1) for v in value)
    if isinstance(value, np.ndarray):
        value = value.copy()
        value.setflags(write=False)
        return value
    if isinstance(value, _IMMUTABLE):
        return value
    raise _ModuleState(f"a {type(value).__name__}")


_INPLACE = {
    "+=": operator.iadd, "-=": operator.isub, "*=": operator.imul, "/=": operator.itruediv, "%=": operator.imod,
    "**=": operator.ipow, "<<=": operator.ilshift, ">>=": operator.irshift, "|=": operator.ior, "^=": operator.ixor,
    "&=": operator.iand, "//=": operator.ifloordiv, "@=": operator.imatmul,
}
assert set(_INPLACE) == set(IOPERATOR_TO_STR.values())


def _guarded_iadd(a, b):
    if isinstance(a, list) and isinstance(b, _SEQUENCES) and len(a) + len(b) > MAX_SEQUENCE:  # l += l
        raise RewardLimit(f"extending a list to {len(a) + len(b)} elements; at most {MAX_SEQUENCE} are allowed")
    return _guarded_add(a, b) if not isinstance(a, (list, np.ndarray)) else operator.iadd(a, b)


_INPLACE["*="], _INPLACE["**="], _INPLACE["<<="] = _guarded_mul, _guarded_pow, _guarded_lshift
_INPLACE["+="], _INPLACE["%="] = _guarded_iadd, _guarded_mod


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
            if budget.deadline != math.inf and clock() > budget.deadline:  # inf: the call timer bounds it
                raise RewardTimeout()
        return True
    return _tick_


def _sandbox_globals(budget: _Budget) -> dict[str, Any]:
    return {
        "__builtins__": {**_BUILTINS, "__import__": _numpy_import}, "__name__": "reward_file",
        "_getattr_": _guarded_getattr, "_getitem_": _guarded_getitem, "_write_": _guarded_write,
        "_getiter_": iter, "_iter_unpack_sequence_": guarded_iter_unpack_sequence,
        "_unpack_sequence_": guarded_unpack_sequence, "_inplacevar_": _inplacevar, "_apply_": _apply,
        **_OPERATOR_GUARDS, "_tick_": _make_tick(budget), "np": _NP, "math": _MATH,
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

    def visit_BinOp(self, node):
        node = super().visit_BinOp(node)
        guard = _BINOPS.get(type(node.op))
        if guard is None:
            return node
        call = ast.Call(func=ast.Name(guard[0], ast.Load()), args=[node.left, node.right], keywords=[])
        return ast.copy_location(call, node)

    def visit_Compare(self, node):
        node = super().visit_Compare(node)
        guard = _COMPARES.get(type(node.ops[0])) if len(node.ops) == 1 else None  # chains keep short-circuiting
        if guard is None:
            return node
        call = ast.Call(func=ast.Name(guard[0], ast.Load()), args=[node.left, node.comparators[0]], keywords=[])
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

    def visit_FormattedValue(self, node):
        spec = node.format_spec
        if spec is not None:  # f"{x:0999999999d}" builds a gigabyte in one C call
            parts = spec.values if isinstance(spec, ast.JoinedStr) else [spec]
            text = "".join(p.value for p in parts if isinstance(p, ast.Constant) and isinstance(p.value, str))
            if not all(isinstance(p, ast.Constant) for p in parts) or re.search(r"\d{4}", text):
                self.add(node, "format-spec", "an f-string format spec must be a literal with widths and "
                                              "precisions below 1000")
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
        self._check_defaults(node)
        self.generic_visit(node)

    def visit_Lambda(self, node):
        self._check_defaults(node)
        self.generic_visit(node)

    def _check_defaults(self, node):
        a = node.args
        for default in [*a.defaults, *(d for d in a.kw_defaults if d is not None)]:
            if not _is_literal(default):
                self.add(default, "mutable-default", "a default argument value must be a literal number, string, "
                         "None or tuple of them: any other default is created once and can keep state between "
                         "calls (a reward must be a pure function of obs); use a module-level constant instead")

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


def _is_literal(node) -> bool:
    if isinstance(node, ast.Constant):
        return True
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        return _is_literal(node.operand)
    return isinstance(node, ast.Tuple) and all(_is_literal(e) for e in node.elts)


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


class _CallTimer:
    """The CPU-time limit of one call in the main thread, by signal: ITIMER_PROF's SIGPROF raises
    `RewardTimeout` at the next bytecode the interpreter runs, so also right after a long C call returns
    (the `_tick_` deadline is read only every 64 loop iterations, and only inside the file's code).
    Elsewhere (other threads cannot take signals) the tick deadline alone bounds a call."""

    armed = False  # set only while a call runs: a late signal after the call is ignored

    @classmethod
    def start(cls, seconds: float) -> bool | None:
        """Arm the timer; None where it cannot be used (not the main thread)."""
        if threading.current_thread() is not threading.main_thread():
            return None
        if signal.getsignal(signal.SIGPROF) != cls._on_signal:  # installed once, left in place: it
            signal.signal(signal.SIGPROF, cls._on_signal)  # ignores the signal while no call runs
        cls.armed = True
        signal.setitimer(signal.ITIMER_PROF, seconds)
        return True

    @classmethod
    def disarm(cls) -> None:
        cls.armed = False

    @classmethod
    def stop(cls, started) -> None:
        cls.armed = False
        if started:
            signal.setitimer(signal.ITIMER_PROF, 0)

    @classmethod
    def _on_signal(cls, signum, frame):
        if cls.armed:
            cls.armed = False
            raise RewardTimeout()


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
        if _validate:
            _compile(source, filename)  # the static refusals need no child process
            # the file's first run (module level and sample calls) may crash, hang inside one C call or
            # exhaust memory: it happens in a child process with limits (see reward_isolation)
            self.component_names = validate_isolated(self)
        self._define()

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
        except RewardLimit as err:
            raise _rejected(self.filename, _error_line(err, self.filename), "size-limit",
                            f"the module-level code exceeded a size limit: {err}") from None
        except MemoryError as err:
            raise _rejected(self.filename, _error_line(err, self.filename), "memory-limit",
                            f"the module-level code exceeded the memory limit (MemoryError; a validation may use "
                            f"{MEMORY_LIMIT_BYTES // 2**20} MiB)") from None
        except Exception as err:
            raise _rejected(self.filename, _error_line(err, self.filename), "runtime-error",
                            f"the module-level code raised {type(err).__name__}: {err}") from None
        finally:
            self._budget.deadline = math.inf
        for key, value in list(namespace.items()):
            if not key.startswith("_"):
                try:
                    namespace[key] = _freeze(value)
                except _ModuleState as err:
                    raise _rejected(self.filename, None, "module-state",
                                    f"the module-level name `{key}` holds {err.what}, which keeps state between "
                                    "calls; a reward must be a pure function of obs (compute such values inside "
                                    "compute_reward)") from None
        fn = namespace.get("compute_reward")
        if not isinstance(fn, types.FunctionType):
            raise _rejected(self.filename, self._def_line, "missing-compute-reward",
                            f"`compute_reward` is a {type(fn).__name__} after the module ran, not a function")
        self._fn = fn
        self.per_agent = namespace.get("PER_AGENT", False) is True

    def _validate(self, on_call=None):
        """The sample runs; `on_call(label)` is told before each call (the isolating child's watchdog)."""
        on_call = on_call or (lambda label: None)
        n = self.n_agents
        samples = [(f"sample observation {seed}", sample_reward_obs(n, seed)) for seed in range(N_SAMPLE_SEEDS)]
        samples += _edge_observations(n)
        total = 0.0
        for label, obs in samples:
            on_call(f"compute_reward on the {label}")
            start = _clock()
            try:
                r, comps = self._call(obs)
            except _Problem as p:
                raise _rejected(self.filename, p.line, p.rule, f"{p.message} ({label})") from None
            total += _clock() - start
            if not self.component_names:
                self.component_names = list(comps)
        if self.per_agent:
            self._check_per_agent(samples, on_call)
        mean = total / len(samples)
        if mean > self.time_limit_s:
            raise _rejected(self.filename, self._def_line, "time-limit",
                            f"compute_reward took {1e3 * mean:.1f} ms of CPU per call on average over {len(samples)} "
                            f"sample observations; the limit is {1e3 * self.time_limit_s:.0f} ms")

    def _check_per_agent(self, samples, on_call):
        """PER_AGENT = True lets the task evaluate all environments' agents in one call; verify the promise.

        Two sample observations are stacked along the agent axis (their `step` becomes a per-agent array);
        the stacked call must give exactly the rows of the separate calls.
        """
        for (la, a), (lb, b) in zip(samples[:-1], samples[1:]):
            on_call(f"compute_reward on the {la} and {lb} stacked (PER_AGENT check)")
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
        timer = _CallTimer.start(self.call_limit_s)
        # the signal bounds the call in the main thread; elsewhere the tick reads the thread's CPU clock (a
        # syscall that costs up to hundreds of us on a busy machine, so it is not read where not needed)
        budget.deadline = math.inf if timer is not None else _clock() + self.call_limit_s
        try:
            with np.errstate(all="ignore"):
                out = self._fn(obs)
            _CallTimer.disarm()
        except RewardTimeout as err:
            raise _Problem(f"compute_reward did not return within {self.call_limit_s:.3g} s of CPU (an endless "
                           "loop?) and was interrupted here", _error_line(err, self.filename), "time-limit") from None
        except RewardLimit as err:
            raise _Problem(f"compute_reward exceeded a size limit: {err}", _error_line(err, self.filename),
                           "size-limit") from None
        except MemoryError as err:
            raise _Problem(f"compute_reward exceeded the memory limit (MemoryError; a validation may use "
                           f"{MEMORY_LIMIT_BYTES // 2**20} MiB)", _error_line(err, self.filename), "memory-limit") from None
        except Exception as err:
            raise _Problem(f"compute_reward raised {type(err).__name__}: {err}", _error_line(err, self.filename),
                           "runtime-error") from None
        finally:
            _CallTimer.stop(timer)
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
    """A reward from a directory holding reward.py, or from the .py file itself (or a shipped name, `human`)."""
    p = shipped(path)
    file = p / "reward.py" if p.is_dir() else p
    if not file.is_file():
        raise FileNotFoundError(f"no reward file at {file} (expected a directory holding reward.py, or a .py file)")
    try:
        source = file.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise RewardRejected("the file is not UTF-8 text", rule="not-text", filename=str(file)) from None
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
