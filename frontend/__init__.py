"""The PMBM front end (paper §III): Poisson and Bernoulli components, global hypotheses,
Murty's k-best assignment (docs/pmbm.md §Hypotheses), the particle filter and its proposal
(docs/particles.md)."""
