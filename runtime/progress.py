"""Progress bars that stay readable in logs: live on a terminal, a line every 10 s otherwise.

A process that reports its progress elsewhere (a background retraining writes it to a file the
cell's HMI reads: runtime/learning/retrain.py) sets its own bar factory with
:func:`set_progress_factory`; the bar must have tqdm's ``update``, ``set_postfix`` and
``close``."""

from __future__ import annotations

import sys
from collections.abc import Callable

_factory: Callable | None = None


def set_progress_factory(factory: Callable | None) -> None:
    """``factory(total, desc, unit)`` makes every progress bar of this process (None: tqdm)."""
    global _factory
    _factory = factory


def progress_bar(total: int, desc: str, unit: str):
    if _factory is not None:
        return _factory(total, desc, unit)
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit=unit, mininterval=0.1 if tty else 10.0,
                dynamic_ncols=tty)
