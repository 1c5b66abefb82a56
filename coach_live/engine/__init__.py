"""The comparison engine: a pure library of incremental stages composed by the Comparator.

Importing this package is cheap: it imports no stage.  Use the submodules, e.g.
``from coach_live.engine.comparator import Comparator`` and
``from coach_live.engine.expert import Expert``.  The engine imports no socket, GL or driver code,
which is what lets offline compare and live runs share one code path.
"""

from __future__ import annotations
