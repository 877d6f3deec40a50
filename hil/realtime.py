"""What a process paced by a 2 ms clock needs from the interpreter.

A full collection of the interpreter's cyclic garbage collector traverses every live container
object.  After the command line's imports a process holds ~210,000 of them; one full collection
then takes ~80 ms here (measured in ``twin run``) -- four times the rig drive's 20 ms watchdog,
which tripped once a minute with the host alive, and forty ticks of the emulator's clock.
:func:`frozen_heap` collects once before the paced part of a process and freezes what exists
(``gc.freeze``: the collector ignores those objects from then on); it keeps watching what the
paced part allocates, which is little, and hands the frozen objects back at the end.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Collect, then freeze the heap for the duration of the block (see the module)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
