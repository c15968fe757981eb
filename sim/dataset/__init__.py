"""Dataset generator and reader: the splits of Section IV-B rendered from the simulated arm.

* :mod:`sim.dataset.format` — file names, format version and label columns on disk
* :mod:`sim.dataset.plan` — which trials a split holds, and their seeds
* :mod:`sim.dataset.render` — frames and labels of planned trials (one process or a pool)
* :mod:`sim.dataset.storage` — JPEG or raw shards and the content hash
* :mod:`sim.dataset.generate` — writing splits atomically, resuming complete ones
* :mod:`sim.dataset.reader` — the manifest and a split's frames and labels

The command line (``grasp sim dataset``) is in :mod:`sim.cli_dataset`.
"""

from sim.dataset.format import FORMAT_VERSION, LABEL_COLUMNS, LABELS, MANIFEST, SPLIT_INFO
from sim.dataset.generate import generate
from sim.dataset.plan import TrialSpec, plan_split, shuffled_permutations, splits_for
from sim.dataset.reader import FrameStore, Split, load_split, read_manifest

__all__ = [
    "FORMAT_VERSION",
    "LABELS",
    "LABEL_COLUMNS",
    "MANIFEST",
    "SPLIT_INFO",
    "FrameStore",
    "Split",
    "TrialSpec",
    "generate",
    "load_split",
    "plan_split",
    "read_manifest",
    "shuffled_permutations",
    "splits_for",
]
