"""Robust kernels by name, without GTSAM: what ``--robust KERNEL[:PARAMETER]`` accepts
(docs/smoother.md §Factor graph); :func:`slam5g.factors.adapter.noise_model` builds them."""

from __future__ import annotations

import math

#: Each kernel's parameter (whitened units) of 95 % asymptotic efficiency on Gaussian errors
#: (Huber 1964; Holland & Welsch 1977): the default when a kernel is named without one.
ROBUST_DEFAULTS = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851}


def parse_robust(text: str) -> tuple[str, float]:
    """``KERNEL`` or ``KERNEL:PARAMETER`` (e.g. ``huber``, ``cauchy:1``) as (kernel, parameter);
    the parameter defaults to :data:`ROBUST_DEFAULTS` and must be a positive finite number."""
    kernel, colon, value = text.partition(":")
    if kernel not in ROBUST_DEFAULTS:
        raise ValueError(
            f"found {text!r}, expected KERNEL[:PARAMETER] with KERNEL one of {', '.join(ROBUST_DEFAULTS)}"
        )
    if not colon:
        return kernel, ROBUST_DEFAULTS[kernel]
    try:
        parameter = float(value)
    except ValueError:
        raise ValueError(f"found {text!r}, expected a number after '{kernel}:'") from None
    if not math.isfinite(parameter) or parameter <= 0:
        raise ValueError(f"found {text!r}, expected a positive finite parameter")
    return kernel, parameter
