"""The K-Lane-Sim network ``klane app`` pre-labels with (klane's model zoo, ``sim-drives-rnf``): the ``sim-drives``
recipe with an RNF correlator. The same projector encoder, head, data, optimiser, epochs, batch and seed as the
zoo's GFC (the ``sim-drives`` preset), its global feature correlator swapped for an RNF-S13 of about its size
(399,024 parameters against 320,688; 1.6 MB), so the two differ only in the correlator, as the paper's Table 1 rows
do (docs/demo.md#the-papers-ordering-on-unseen-drives; bench/bench_paper_order.py).

The recipe (the same tree as ``sim-drives``; docs/sim.md#the-shipped-models):

    klane synth simdrives --frames 2000 --seed 28 --drive-frames 2 --frame-gap 25m \\
        --test-split drives --test-fraction 0.05 --lean --pcd-format binary_compressed --workers 2
    klane train --config sim-drives-rnf --data-root simdrives --out runs/sim-drives-rnf
"""

from klane.presets.demo import rnf_counterpart
from klane.presets.sim_drives import config as sim_drives_config


def config():
    return rnf_counterpart(sim_drives_config())
