"""A progress bar for long loops (pool building, training, evaluation) that stays silent when
disabled or when stderr is not a terminal. It imports no torch, so every layer may use it."""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


def progress_bar(total: int, description: str, enabled: bool):
    return tqdm(
        total=total, desc=description, disable=not (enabled and sys.stderr.isatty()), leave=False, dynamic_ncols=True
    )
