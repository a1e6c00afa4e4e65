"""LCM construction and the lockstep stepping of two simulators that share one in-process LCM.

Every ``DrakeLcm`` of the hardware path is made by :func:`make_lcm`, so that one place checks URLs (and
tests can check that nothing but ``memq://`` is ever opened). A ``memq://`` LCM is an in-memory queue of
one ``DrakeLcm`` object: both ends of an in-process run must share that object, not just its URL.
"""

from __future__ import annotations

import itertools

from h2a_drake.errors import H2AError

_SCHEMES = ("memq://", "udpm://", "udp://", "file://", "tcpq://")
_counter = itertools.count()


def make_lcm(url: str):
    """A ``DrakeLcm`` for ``url``, with one clear line when the URL is malformed."""
    from pydrake.lcm import DrakeLcm

    if not isinstance(url, str) or not url.startswith(_SCHEMES):
        raise H2AError(f"bad LCM URL {url!r}: expected one of {', '.join(s + '...' for s in _SCHEMES)}")
    try:
        return DrakeLcm(url)
    except RuntimeError as e:
        raise H2AError(f"cannot open LCM {url!r}: {str(e).strip().splitlines()[0]}") from e


def in_process_lcm(tag: str = "h2a"):
    """A fresh in-memory LCM (``memq://``) for the two ends of an in-process run; never touches a network."""
    return make_lcm(f"memq://{tag}-{next(_counter)}")


def advance_lockstep(simulators, t_end: float, dt: float, on_step=None) -> None:
    """Advances ``simulators`` together to ``t_end`` in steps of ``dt``, each to the same time in turn.

    Two processes on a wire, serialised: the first simulator runs to ``t``, then the second, and so on; a
    message published during one's step is handled by the other's next LCM poll. ``on_step(t)`` is called
    after each step (for measurements and fault injection).
    """
    if dt <= 0:
        raise ValueError(f"lockstep dt must be > 0, got {dt}")
    t = max(s.get_context().get_time() for s in simulators)
    while t < t_end - 1e-12:
        t = min(t + dt, t_end)
        for simulator in simulators:
            simulator.AdvanceTo(t)
        if on_step is not None:
            on_step(t)
