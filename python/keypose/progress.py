"""Progress of long work: a tqdm bar on a terminal; one line per stage anywhere else.

With output redirected (an experiment's log, CI) every redraw of a bar would be written, so a
log holds mostly bar frames. There the same calls print one line when the stage ends: what it
did, how many, how long, and its last postfix (e.g. the loss or the success rate).
"""

from __future__ import annotations

import sys
import time


class StageLine:
    """The tqdm calls the package uses (update, set_postfix, close, n, refresh), printing one
    line at close; silent when not ``enabled``."""

    def __init__(self, total=None, desc: str = "", unit: str = "it", initial: int = 0, enabled: bool = True):
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self.enabled = enabled
        self.postfix = ""
        self.start = time.perf_counter()
        self.closed = False

    def update(self, n: int = 1) -> None:
        self.n += n

    def refresh(self) -> None:
        pass

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.enabled:
            count = f"{self.n}/{self.total}" if self.total is not None else f"{self.n}"
            tail = f" ({self.postfix})" if self.postfix else ""
            print(
                f"{self.desc}: {count} {self.unit} in {time.perf_counter() - self.start:.1f} s{tail}",
                file=sys.stderr,
                flush=True,
            )

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(total=None, *, desc: str, unit: str = "it", enabled: bool = True, initial: int = 0, leave: bool = True):
    """A progress bar for ``total`` units of work: tqdm when stderr is a terminal, else a
    :class:`StageLine` (nothing at all when not ``enabled``)."""
    if not enabled or not sys.stderr.isatty():
        return StageLine(total, desc, unit, initial, enabled=enabled)
    from tqdm.auto import tqdm  # imported only for a terminal: it costs a twentieth of a second

    return tqdm(total=total, desc=desc, unit=unit, initial=initial, file=sys.stderr, dynamic_ncols=True, leave=leave)


def iterate(items, *, desc: str, unit: str = "it", enabled: bool = True):
    """Yields ``items`` while a :func:`progress` bar counts them."""
    items = list(items)
    bar = progress(len(items), desc=desc, unit=unit, enabled=enabled)
    try:
        for item in items:
            yield item
            bar.update(1)
    finally:
        bar.close()
