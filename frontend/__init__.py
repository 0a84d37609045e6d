"""The PMBM front end (paper §III): Poisson and Bernoulli components, global hypotheses,
Murty's k-best assignment, the particle filter and its proposal (docs/pmbm.md)."""
