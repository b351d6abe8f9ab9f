"""The resolved-face check (scripts/resolved_face.py): the claims docs/simulator.md quotes from it."""

import importlib.util
import sys
from pathlib import Path

import pytest

from sim.contact import FaceGeometry, closed_form_ratio

_SPEC = importlib.util.spec_from_file_location(
    "resolved_face", Path(__file__).resolve().parents[2] / "scripts" / "resolved_face.py")
resolved = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault("resolved_face", resolved)  # dataclasses look their module up
_SPEC.loader.exec_module(resolved)
MESH = resolved.Mesh(1, 1, 6)


def test_without_shear_a_resolved_face_is_the_lam_law():
    # independent columns: each pillar column is tissue on a rigid support, each annulus column
    # tissue in series with the annulus, so the split is the paper's (1 + lam)/(1 + lam + A)
    face = FaceGeometry(2, 2, 1.0, 11.6, 24.0, 2.6)
    resolved.SHEAR_PER_YOUNG, saved = 0.0, resolved.SHEAR_PER_YOUNG
    try:
        fr = resolved.ratio(30.0, 3.0, face, MESH)
    finally:
        resolved.SHEAR_PER_YOUNG = saved
    assert fr == pytest.approx(float(closed_form_ratio(30.0, 3.0, face)), rel=1e-9)


def test_tissue_bridges_a_small_pillar_and_follows_the_lam_law_over_a_wide_one():
    small = FaceGeometry(3, 3, 1.0, 11.6, 24.0, 2.6)
    f2, f6 = (resolved.ratio(30.0, t, small, MESH)[1, 1] for t in (2.0, 6.0))
    assert f2 / f6 < 1.02  # nearly independent of T at a 0.28 mm pillar
    assert f6 > 3 * float(closed_form_ratio(30.0, 6.0, small))  # and far above the lam law
    wide = FaceGeometry(3, 3, 100.0, 11.6, 24.0, 2.6)  # 28 mm pillars: the Winkler limit
    w2, w6 = (resolved.ratio(30.0, t, wide, MESH)[1, 1] for t in (2.0, 6.0))
    law = float(closed_form_ratio(30.0, 2.0, wide) / closed_form_ratio(30.0, 6.0, wide))
    assert w2 / w6 == pytest.approx(law, rel=0.02)
