"""The operating envelope: per (cell, environment), an anytime-valid decision whether the
CNN's percept lies in the cell's safe ball more than a share tau of the time.

Parts (one job each):
    ``sequential``  e-processes and confidence sequences on a Bernoulli stream; the map's
                    error rule (e-BH, Holm, Bonferroni); the fixed design's Wilson decisions
    ``study``       ``run_envelope``: adaptive draws from a pool of perceived samples
                    (``PoolSource``), resumable, into ``envelope.json`` and ``envelope.csv``
    ``render``      ``RenderSource``: without a pool, new test images rendered and
                    perceived where they are worth most, each from its own seed
    ``worst``       each cell's worst environment (envelope.json's ``cells``)
    ``corners``     ``run_corners``: per (cell, environment), a CMA-ES search for the
                    percept furthest outside its ball, against uniform draws; the
                    witnesses (``explorer corners``), kept out of every estimate

Its pictures are ``explorer.report.envelope_maps``; the command is ``explorer envelope``.

    >>> from explorer.envelope import EnvelopeConfig, run_envelope
    >>> result = run_envelope("abstraction.json", "samples/test", "envelope/",
    ...                       EnvelopeConfig(tau=0.9, alpha=0.05))
"""

from explorer.envelope.sequential import RULES as RULES
from explorer.envelope.study import EnvelopeConfig as EnvelopeConfig
from explorer.envelope.study import EnvelopeResult as EnvelopeResult
from explorer.envelope.study import read_envelope as read_envelope
from explorer.envelope.study import run_envelope as run_envelope

__all__ = ["RULES", "EnvelopeConfig", "EnvelopeResult", "read_envelope", "run_envelope"]
