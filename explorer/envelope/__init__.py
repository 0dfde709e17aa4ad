"""The operating envelope: per (cell, environment), an anytime-valid decision whether the
CNN's percept lies in the cell's safe ball at least a share tau of the time.

Parts (one job each):
    ``sequential``  e-processes and confidence sequences on a Bernoulli stream; the map's
                    error rule (e-BH, Holm, Bonferroni); the fixed design's Wilson decisions
"""

from explorer.envelope.sequential import RULES as RULES

__all__ = ["RULES"]
