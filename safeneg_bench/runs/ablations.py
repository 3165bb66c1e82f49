"""Ablations over the data mix (NOPE paper, Section V-C): the split varied one field at a time,
the others kept at the default split."""

from __future__ import annotations

import dataclasses

from safeneg_bench.data import SplitConfig
from safeneg_bench.errors import InputError

# name -> (SplitConfig field, values)
ABLATIONS: dict[str, tuple[str, tuple]] = {
    "neg_size": ("n_neg", (5, 10, 25, 50, 100)),  # |D_N|
    "union_size": ("n_union", (100, 200, 300, 400, 500)),  # |D_U|
    "union_ratio": ("union_neg_fraction", (0.2, 0.35, 0.5, 0.65, 0.8)),  # non-preferred fraction of D_U
}


def ablation_splits(name: str, base: SplitConfig | None = None) -> list[SplitConfig]:
    if name not in ABLATIONS:
        raise InputError(f"unknown ablation {name!r}; expected one of {', '.join(ABLATIONS)}")
    field, values = ABLATIONS[name]
    return [dataclasses.replace(base or SplitConfig(), **{field: value}) for value in values]
