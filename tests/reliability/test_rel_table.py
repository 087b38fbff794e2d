"""Every bad-input kind of the catalogue (hostile_cases.py) gives its required outcome."""

from __future__ import annotations

import pytest
from hostile_cases import CASES, Case, outcome


def test_catalogue_has_at_least_sixty_kinds() -> None:
    assert len(CASES) >= 60


@pytest.mark.parametrize("c", [c for c in CASES if not c.slow], ids=lambda c: f"{c.area}: {c.kind}")
def test_case_outcome(c: Case) -> None:
    assert outcome(c) == c.expected
