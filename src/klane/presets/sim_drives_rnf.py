"""The ``sim-drives`` recipe with an RNF correlator: the same projector encoder, head, data, optimiser, epochs,
batch and seed as the shipped GFC (the ``sim-drives`` preset), its global feature correlator swapped for an
RNF-S13 of about its size (399,024 parameters against 320,688), so the two differ only in the correlator, as the
paper's Table 1 rows do (docs/demo.md#the-papers-ordering-on-unseen-drives; bench/bench_paper_order.py).
"""

from klane.presets.demo import rnf_counterpart
from klane.presets.sim_drives import config as sim_drives_config


def config():
    return rnf_counterpart(sim_drives_config())
