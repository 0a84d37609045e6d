"""The physical layer (paper §II-B/C, §V-A/B): path sets from a geometric rough-surface model,
the noisy OFDM/MIMO channel observation, the channel-parameter estimator that turns it into
clusters, the single-path Cramér–Rao bound (docs/phy.md).  It uses ``model``; ``slam5g`` uses it."""
