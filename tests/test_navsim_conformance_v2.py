"""NAVSIM conformance on the fixture's v2 metric caches: the tests of test_navsim_conformance.py (which checks
the v1.1 caches) on the v2 ones."""

from __future__ import annotations

import pytest
from test_navsim_conformance import (  # noqa: F401 (collected here, with this module's fixture)
    import_scenes,
    test_drop_in_accepts_paths_mappings_and_repeats,
    test_navsim_pdm_score_columns,
    test_score_agrees_with_navsim,
)


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    return import_scenes("v2", tmp_path_factory)
