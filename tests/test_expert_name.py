"""A stored expert's name is checked as a whole string: a trailing newline is refused.

``re.match`` with ``$`` matches before a final ``\\n``, so ``"serve\\n"`` used to pass and became a
file name with a newline in it.
"""

from __future__ import annotations

import pytest

from coach_live.engine.expert import check_name, stored_path
from coach_live.errors import ExpertError


@pytest.mark.parametrize("name", ["serve\n", "a" * 64 + "\n"])
def test_trailing_newline_is_refused_and_the_name_without_it_passes(name):
    with pytest.raises(ExpertError, match="invalid expert name"):
        check_name(name)
    with pytest.raises(ExpertError, match="invalid expert name"):
        stored_path(name)
    assert check_name(name[:-1]) == name[:-1]
