"""USD's own diagnostics (Tf warnings and status messages) as the project's one-line warnings.

USD prints its warnings on stderr (``Warning: in _ReportErrors at line 3326 of .../stage.cpp --
Could not load sublayer @missing.usda@ ...``) unless a Tf diagnostic delegate is installed.
:func:`usd_diagnostics` installs one (``UsdUtils.CoalescingDiagnosticDelegate``, the delegate
usd-core exposes to Python) for the duration of a ``with`` block: nothing reaches stderr, and
each distinct message becomes ``"USD: <message>"`` in :attr:`UsdDiagnostics.messages`, without
the C++ location and the ``(instantiating stage on stage @...@ <0x...>)`` suffix, so the same
problem seen by two stages (the input and the root layer written over it) is listed once.

Tf *errors* are not routed here: in Python they are raised as ``Tf.ErrorException`` and the
callers turn them into one-line errors. Blocks may nest; every active delegate receives every
diagnostic, and the caller that prints deduplicates by text.
"""

from __future__ import annotations

import re
from contextlib import contextmanager

__all__ = ["UsdDiagnostics", "usd_diagnostics", "clean_message", "new_messages"]

_CONTEXT = re.compile(r"\s*\((?:instantiating stage|recomposing stage)[^()]*(?:\([^()]*\)[^()]*)*"
                      r"\)\s*$")
_ADDRESS = re.compile(r"\s*<0x[0-9a-fA-F]+>")
_IN_PRIM = re.compile(r"^In <[^>]*>: ")


def clean_message(text: str) -> str:
    """One line of a Tf diagnostic's commentary: stage-instance context and addresses removed."""
    text = " ".join(str(text).split())
    text = _CONTEXT.sub("", text)
    return _ADDRESS.sub("", text).strip()


class UsdDiagnostics:
    """Diagnostics collected by :func:`usd_diagnostics` (``messages``: one line each, unique)."""

    def __init__(self):
        self.messages: list[str] = []
        self._seen: set[str] = set()

    def _take(self, delegate) -> None:
        for item in delegate.TakeUncoalescedDiagnostics():
            text = clean_message(getattr(item, "commentary", "") or "")
            if text and text not in self._seen:
                self._seen.add(text)
                self.messages.append(f"USD: {text}")


@contextmanager
def usd_diagnostics():
    """``with usd_diagnostics() as diag:`` — USD warnings inside go to ``diag.messages``."""
    from pxr import UsdUtils

    diag = UsdDiagnostics()
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        yield diag
    finally:
        diag._take(delegate)
        del delegate


def new_messages(usd_messages: list[str], said: list[str]) -> list[str]:
    """The lines of ``usd_messages`` whose text none of ``said`` already holds (a composition
    error is both a USD warning and one of the scene reader's own lines)."""
    text = "\n".join(said)
    return [m for m in usd_messages
            if _IN_PRIM.sub("", m.removeprefix("USD: ")) not in text]
