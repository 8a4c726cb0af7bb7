"""Indicator functions f(τ) that boost ranks trajectories by (paper §4.2, App. F).

Built-ins, each a SQL expression over a version's episode columns:

* ``neg_length``      f(τ) = −T                     (the default for multi-goal tasks)
* ``return``          f(τ) = Σ_t r_t
* ``neg_smoothness``  f(τ) = −Sm(τ)                 (Mysore et al. 2021; :func:`smoothness`)
* ``none``            f(τ) = 0                      covered cells never change

and ``"sql: <expression>"``: any scalar SQL expression over episode columns, e.g.
``"sql: -length + 10*success"``, checked by the same sandbox as ``irpo-data sql``.
"""

from __future__ import annotations

import numpy as np

from irpo_data.base.errors import InvalidData
from irpo_data.base.sandbox import check_expression

BUILTINS: dict[str, str] = {
    "neg_length": "-CAST(length AS DOUBLE)",
    "return": '"return"',
    "neg_smoothness": "-smoothness",
    "none": "0.0",
}


def f_input(relation: str) -> str:
    """The episode columns an indicator expression sees: ``success`` as 0/1 so that arithmetic
    such as ``-length + 10*success`` works."""
    return f"(SELECT * REPLACE (CAST(success AS INTEGER) AS success) FROM {relation})"


def smoothness(action: np.ndarray) -> float:
    """Smoothness Sm of an action sequence (T, a), Mysore et al. 2021 (CAPS):

    ``amps = 2/N · |FFT(a)|[0 : N/2]``, ``Sm = mean(amps · linspace(0, 1, N/2))``, averaged over
    the action dimensions. Lower is smoother; an episode of one step has Sm = 0.
    """
    a = np.asarray(action, dtype=np.float64).reshape(len(action), -1)
    n = len(a)
    half = n // 2
    if half == 0:
        return 0.0
    amps = 2.0 / n * np.abs(np.fft.fft(a, axis=0))[:half]
    return float(np.mean(amps * np.linspace(0.0, 1.0, half)[:, None]))


def indicator_sql(f: str) -> str:
    """The SQL expression of indicator ``f`` (a built-in name or ``"sql: <expr>"``)."""
    if f in BUILTINS:
        return BUILTINS[f]
    if f.startswith("sql:"):
        expr = f[4:].strip()
        if not expr:
            raise InvalidData("empty indicator expression after 'sql:'")
        check_expression(expr)
        return f"({expr})"
    known = ", ".join(BUILTINS)
    raise InvalidData(f"unknown indicator f {f!r}; use one of {known} or 'sql: <expression>'")
