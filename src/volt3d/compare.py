"""Whether a candidate replaces what ships: a paired comparison over sets of samples scored by both.

Two segmenters (or models) scored on the same samples differ from sample to sample far more than their
means do, so a set's mean moves by about ±0.005 between near-identical candidates at 256 samples, and
"better on every set" refuses nearly every small change. :func:`verdict` decides with the spread of the
paired differences instead (the rule of ``docs/segmenter.md``, "How a stage ships", fixed before the
candidates it first decided were scored on its samples):

- for every set s, the paired differences d_i = candidate_i − shipped_i give a mean Δ_s and its standard
  error SE_s = sd(d) / √n;
- over the S sets, weighted alike, Δ = mean_s Δ_s with SE = √(Σ_s SE_s²) / S;
- the candidate ships when Δ − z·SE > 0 (better over the sets, beyond their noise) and no set falls
  beyond its own noise: Δ_s + z·SE_s ≥ 0 for every s.

z is 1.96 for one candidate (a one-sided 2.5 % chance of shipping one no better); for k candidates judged
on the same samples, :func:`z_for` gives Bonferroni's z at 0.025 / k.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from statistics import NormalDist

import numpy as np

Z = 1.96


def z_for(candidates: int, alpha: float = 0.025) -> float:
    """The one-sided normal quantile at ``alpha / candidates`` (1.96 for one candidate)."""
    if candidates < 1:
        raise ValueError(f"candidates must be at least 1, got {candidates}")
    return round(NormalDist().inv_cdf(1.0 - alpha / candidates), 3)


def paired(shipped: Sequence[float], candidate: Sequence[float]) -> dict[str, float]:
    """Mean paired difference (candidate − shipped), its standard error and the number of samples."""
    a, b = np.asarray(shipped, dtype=np.float64), np.asarray(candidate, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or a.size < 2:
        raise ValueError(f"paired scores need two equal 1-D sequences of at least 2 samples, got shapes "
                         f"{a.shape} and {b.shape}")
    d = b - a
    return {"delta": float(d.mean()), "se": float(d.std(ddof=1) / math.sqrt(d.size)), "n": int(d.size)}


def verdict(shipped: Mapping[str, Sequence[float]], candidate: Mapping[str, Sequence[float]],
            z: float = Z) -> dict:
    """The rule of the module docstring over the sets both score (the same keys, the same samples in the
    same order). Returns the per-set figures, the pooled Δ, SE and lower bound, ``ships`` and why."""
    if set(shipped) != set(candidate) or not shipped:
        raise ValueError(f"the two must score the same sets: {sorted(shipped)} against {sorted(candidate)}")
    sets = {k: paired(shipped[k], candidate[k]) for k in shipped}
    delta = float(np.mean([s["delta"] for s in sets.values()]))
    se = math.sqrt(sum(s["se"] ** 2 for s in sets.values())) / len(sets)
    falls = [k for k, s in sets.items() if s["delta"] + z * s["se"] < 0]
    lower = delta - z * se
    if falls:
        why = f"falls beyond its noise on {', '.join(falls)}"
    elif lower <= 0:
        why = f"not better beyond the noise: {delta:+.4f} ± {z:g} × {se:.4f}"
    else:
        why = f"better by {delta:+.4f} (lower bound {lower:+.4f}), no set falls beyond its noise"
    return {"sets": sets, "delta": delta, "se": se, "z": z, "lower": lower, "falls": falls,
            "ships": not falls and lower > 0, "why": why}
