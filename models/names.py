"""The names of the recognition heads: one spelling, lower case (``bmlp``), used by the
head registry (:mod:`models.heads`), checkpoints, CLIs and the console's wire protocol.
Reports print :func:`display_name` (``BMLP``). Imports nothing heavy, so the console's
protocol and ``grasp --help`` can use it without loading torch."""

from __future__ import annotations

from typing import Literal, get_args

#: Every head kind (Section IV-A): the two Bayesian heads and their deterministic baselines.
HeadKind = Literal["bmlp", "bgru", "mlp", "gru"]
HEAD_KINDS: tuple[HeadKind, ...] = get_args(HeadKind)

#: The heads with MC-dropout and an aleatoric output: the ones the console can run
#: (autonomy needs the three uncertainties and the calibration network).
BayesianKind = Literal["bmlp", "bgru"]
BAYESIAN_KINDS: tuple[BayesianKind, ...] = get_args(BayesianKind)

assert set(BAYESIAN_KINDS) <= set(HEAD_KINDS)


def display_name(kind: str) -> str:
    """How reports and tables print a head kind: ``bmlp`` → ``BMLP``."""
    return kind.upper()
