"""Backends: the estimate every backend returns, the filtering backend, the GTSAM smoothing of
the filter's hypotheses and the Cramér–Rao bounds (docs/smoother.md, docs/bounds.md)."""
