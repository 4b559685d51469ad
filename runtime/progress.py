"""Progress bars that stay readable in logs: live on a terminal, a line every 10 s otherwise."""

from __future__ import annotations

import sys


def progress_bar(total: int, desc: str, unit: str):
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit=unit, mininterval=0.1 if tty else 10.0,
                dynamic_ncols=tty)
