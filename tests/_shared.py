"""Paths to ../shared; tests that need it skip with a message when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PUBLISHED = SHARED / "models" / "published"
XPLANE = SHARED / "xplane" / "smaller_ims"


def published(name: str) -> Path:
    """Path of a published network in ../shared, skipping the test when it is absent."""
    path = PUBLISHED / name
    if not path.exists():
        pytest.skip(f"{path} not found: ../shared/models/published is needed for this test")
    return path


def xplane_dir() -> Path:
    if not (XPLANE / "labels.csv").exists():
        pytest.skip(f"{XPLANE} not found: ../shared/xplane is needed for this test")
    return XPLANE
