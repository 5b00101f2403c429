"""Compiled helpers shared by the world and the agent: the `jit` decorator, and the
float functions whose CPython results a compiled step must reproduce bit for bit.

Why numba: a plain PyPI wheel (no compiler at install), kernels stay Python source next
to the code they replace, and its cache keeps the machine code on disk (__pycache__), so
only the first process after an install or an edit pays the compile.

`hypot` is CPython's `math.hypot` of two numbers (Modules/mathmodule.c, `vector_norm`:
scaling by a power of two, error-free squaring and summation, one differential
correction), not the C library's: the two differ in the last bit for ~0.6% of inputs,
and distances feed the features and the exploration reward. tests/test_compiled.py
compares it with `math.hypot` on millions of inputs. `math.atan2`, `math.degrees`, `%`
and `math.sqrt` compile to the same operations as CPython's already.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numba
from numba.core.caching import FunctionCache

# Every source file with compiled functions, relative to the package (tests/test_compiled.py
# checks the list).
KERNEL_SOURCES = (
    "compiled.py", "agent/kernels.py", "agent/encoder.py", "agent/step_rules.py",
    "agent/compiled_step.py", "world/engine_state.py", "run/loop/compiled_steps.py",
    # tables the kernels bake in as constants
    "observation.py", "step_events.py",
)  # fmt: skip


def sources_digest() -> str:
    """sha256 over every KERNEL_SOURCES file: what the compiled machine code depends on."""
    root = Path(__file__).parent
    digest = hashlib.sha256()
    for name in KERNEL_SOURCES:
        digest.update((root / name).read_bytes())
    return digest.hexdigest()


_SOURCES = sources_digest()


class _SourceKeyedCache(FunctionCache):
    """numba's on-disk cache, keyed also by the contents of every KERNEL_SOURCES file.
    numba keys a cached function by its own bytecode and file only, so after an edit of
    a kernel that it calls (compiled into it) it would load the old machine code."""

    def _index_key(self, sig, codegen):
        return (*super()._index_key(sig, codegen), _SOURCES)


def jit(func):
    """numba.njit(cache=True, nogil=True, error_model="numpy"), with _SourceKeyedCache."""
    dispatcher = numba.njit(nogil=True, error_model="numpy")(func)
    dispatcher._cache = _SourceKeyedCache(dispatcher.py_func)  # what cache=True sets up
    return dispatcher


_VELTKAMP = 134217729.0  # 2**27 + 1: splits a double into two 26-bit halves
_DBL_MIN = 2.2250738585072014e-308


@jit
def _split(x):
    t = x * _VELTKAMP
    hi = t - (t - x)
    return hi, x - hi


@jit
def _exact_product(x, y):
    """(hi, lo) with hi + lo == x * y exactly (Dekker's mul12)."""
    xh, xl = _split(x)
    yh, yl = _split(y)
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    return z, p - z + q + xl * yl


@jit
def _exact_sum(a, b):
    """(hi, lo) with hi + lo == a + b exactly, for |a| >= |b|."""
    x = a + b
    return x, b - (x - a)


@jit
def hypot(x, y):
    """math.hypot(x, y), bit for bit (CPython >= 3.10 on an IEEE-754 double platform)."""
    x, y = abs(x), abs(y)
    if x != x or y != y:  # CPython: an infinity wins over a NaN
        return math.inf if math.isinf(x) or math.isinf(y) else math.nan
    largest = max(x, y)
    if math.isinf(largest) or largest == 0.0:
        return largest
    back = 1.0
    _, e = math.frexp(largest)
    if e < -1023:  # subnormal: scale up to normal numbers first
        back = _DBL_MIN
        x, y, largest = x / back, y / back, largest / back
        _, e = math.frexp(largest)
    scale = math.ldexp(1.0, -e)  # lossless: largest * scale in [0.5, 1)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (x * scale, y * scale):
        hi, lo = _exact_product(v, v)
        csum, sum_lo = _exact_sum(csum, hi)
        frac1 += lo
        frac2 += sum_lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _exact_product(-h, h)
    csum, sum_lo = _exact_sum(csum, hi)
    frac1 += lo
    frac2 += sum_lo
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)  # differential correction
    return back * (h / scale)
