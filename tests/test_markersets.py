"""Marker-set definitions: loading and checking the TOML, compiling to a weight matrix, the
Harrington hip regression, auto-selection and its errors.

Real labels come from bundled files (the package's CMU 02_05, kineticstoolkit's wheelchair racing);
the Hamner set's virtual-marker chain is checked on the shared Hamner run when present."""

from __future__ import annotations

import numpy as np
import pytest

import functools

from _formats_util import markers
from coach_live.errors import MarkerSetError
from coach_live.io import load_markers
from coach_live.markersets import (MarkerSet, available_markersets, harrington_hjc, load_markerset,
                                   select_markerset)
from coach_live.model import JOINTS
from coach_live.paths import bundled_data_dir


@functools.lru_cache(maxsize=None)
def _cmu():
    """The package's CMU 02_05 markers (byte-identical to shared optical/cmu/cmu_02_05.c3d)."""
    return load_markers(bundled_data_dir() / "cmu_02_05.c3d")


def test_every_shipped_set_loads_and_documents_its_hips():
    names = available_markersets()
    assert {"opencap", "hamner", "sprinter", "cmu41", "gears", "ktk_racing", "ktk_sprintbasket",
            "plugin_gait", "qualisys_cast", "xsens_mvn", "theia"} <= set(names)
    for n in names:
        ms = load_markerset(n)
        assert ms.name == n and ms.description and ms.hip_joint_centres
        assert set(ms.joints) <= set(JOINTS)


def test_apply_is_the_weight_matrix_product():
    d = markers("kineticstoolkit/racing_full.c3d")                # gaps left in it (probes never seen)
    c = load_markerset("ktk_racing").compile(d.labels)
    assert c.weights.shape == (len(c.joints), len(d.labels))  # no non-linear virtual markers
    pos, ok = c.apply(d.points, d.valid)
    # a joint is valid exactly when every marker it weighs is
    need = c.weights != 0
    assert np.array_equal(ok, ~np.einsum("jm,tm->tj", need.astype(int), (~d.valid).astype(int)).astype(bool))
    assert 0 < ok.sum() < ok.size
    assert np.allclose(pos[ok], np.einsum("jm,tmd->tjd", c.weights, np.nan_to_num(d.points))[ok], atol=1e-12)
    full = int(np.flatnonzero(ok.all(axis=1))[0])
    p5, ok5 = c.apply(d.points[full], d.valid[full])  # one frame, as a driver calls it
    assert p5.shape == (len(c.joints), 3) and np.array_equal(p5, pos[full]) and ok5.all()


def test_invalid_marker_invalidates_only_its_joints():
    d = _cmu()
    c = load_markerset("cmu41").compile(d.labels)
    pts, valid = d.points[0].copy(), d.valid[0].copy()
    lelb = [i for i, s in enumerate(d.labels) if s.endswith(":LELB")][0]
    rfwt = [i for i, s in enumerate(d.labels) if s.endswith(":RFWT")][0]
    valid[lelb] = False
    pts[lelb] = np.nan
    pos, ok = c.apply(pts, valid)
    assert not ok[c.joints.index("l_elbow")] and np.isnan(pos[c.joints.index("l_elbow")]).all()
    assert ok[c.joints.index("r_elbow")] and ok[c.joints.index("r_hip")]
    valid[rfwt] = False  # a pelvis marker: both Harrington hips and the pelvis go
    pos, ok = c.apply(pts, valid)
    assert not ok[[c.joints.index(j) for j in ("r_hip", "l_hip", "pelvis")]].any()
    assert ok[c.joints.index("head")]


def test_harrington_regression_in_a_rotated_pelvis():
    pw, pd = 0.24, 0.15
    frame = np.linalg.qr(np.array([[0.3, 1.0, 0.2], [0.9, -0.1, 0.4], [0.1, 0.5, -1.0]]))[0]
    if np.linalg.det(frame) < 0:
        frame[:, 0] *= -1
    x, y, z = frame.T  # anterior, superior, right
    o = np.array([1.0, 2.0, 3.0])
    rasis, lasis, psis = o + pw / 2 * z, o - pw / 2 * z, o - pd * x
    got = harrington_hjc(rasis, lasis, psis, "r")
    want = o + (-0.24 * pd - 0.0099) * x + (-0.30 * pw - 0.0109) * y + (0.33 * pw + 0.0073) * z
    assert np.allclose(got, want, atol=1e-12)
    left = harrington_hjc(rasis, lasis, psis, "l")
    assert np.dot(got - left, z) == pytest.approx(2 * (0.33 * pw + 0.0073))


def test_mismatched_set_lists_missing_labels():
    d = markers("kineticstoolkit/racing_full.c3d")              # head markers, but not CMU's LFHD
    with pytest.raises(MarkerSetError, match="marker set 'cmu41' does not match: missing labels .*LFHD"):
        load_markerset("cmu41").compile(d.labels)


def test_select_names_closest_set_and_missing_labels():
    labels = [s for s in _cmu().labels if not s.endswith(":LFHD")]
    with pytest.raises(MarkerSetError, match="closest is 'cmu41', missing LFHD"):
        select_markerset(labels)
    assert select_markerset(_cmu().labels).name == "cmu41"


def test_unnamed_and_ambiguous_labels():
    with pytest.raises(MarkerSetError, match="unnamed"):
        select_markerset([f"Marker_{i}" for i in range(1, 30)])
    with pytest.raises(MarkerSetError, match="matches several labels"):
        load_markerset("ktk_sprintbasket").compile(["A:Forehead", "B:Forehead", "EarL", "C7", "AcromionL",
                                                    "LateralEpicondyleL", "HandL"])


def test_optional_joints_are_dropped():
    pig = load_markerset("plugin_gait")
    labels = [m for m in pig.required_markers()]
    c = pig.compile(labels)  # no LFIN/RFIN
    assert "r_hand" not in c.joints and "r_wrist" in c.joints
    c2 = pig.compile(labels + ["RFIN", "LFIN"])
    assert "r_hand" in c2.joints


@pytest.mark.parametrize("data, text", [
    ({"name": "x", "joints": {"r_knee": "A"}, "colour": 1}, "unknown key 'colour'"),
    ({"name": "x", "joints": {"r_kne": "A"}}, "did you mean 'r_knee'"),
    ({"name": "x", "joints": {"r_knee": {"weights": {"A": 0.5, "B": 0.4}}}}, "sum to 0.9"),
    ({"name": "x", "joints": {"r_knee": 3}}, "cannot understand 3"),
    ({"name": "x", "joints": {"r_knee": "A"}, "optional": ["head"]}, "optional names"),
    ({"name": "x", "joints": {"r_knee": "A"}, "up": "Q"}, "up = 'Q'"),
    ({"name": "x", "joints": {"r_knee": "v1"}, "virtual": {"v1": ["v2", "A"], "v2": "B"}}, "not defined before"),
    ({"name": "x", "joints": {"r_hip": "h"}, "virtual": {"h": {"harrington": {"side": "right", "rasis": "A",
                                                                           "lasis": "B", "psis": "C"}}}},
     "side = 'r'"),
])
def test_bad_definitions_are_clear_errors(data, text):
    with pytest.raises(MarkerSetError, match=text):
        MarkerSet.from_dict(data, "test set")


def test_set_from_a_toml_path(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('name = "mine"\nhip_joint_centres = "none"\n[joints]\nhead = "HEAD"\n'
                 'chest = { weights = { C7 = 0.75, STRN = 0.25 } }\n')
    ms = load_markerset(p)
    c = ms.compile(["STRN", "HEAD", "C7"])
    pos, ok = c.apply(np.array([[0, 0, 4.0], [1, 1, 1], [0, 0, 0]]), np.ones(3, bool))
    assert c.joints == ("chest", "head") and np.allclose(pos, [[0, 0, 1.0], [1, 1, 1]])
    with pytest.raises(MarkerSetError, match="unknown marker set 'opencapp'; did you mean 'opencap'"):
        load_markerset("opencapp")


def test_dependencies_reach_through_virtual_markers():
    """CMU 02_05: the pelvis is the mean of the two Harrington hips, virtual markers of the four
    waist markers; the shin markers feed no joint."""
    d = _cmu()
    c = load_markerset("cmu41").compile(d.labels)
    deps = {d.labels[i].split(":")[1] for i in np.flatnonzero(c.depends[c.joints.index("pelvis")])}
    assert deps == {"RFWT", "LFWT", "RBWT", "LBWT"}
    assert {d.labels[i].split(":")[1] for i in np.flatnonzero(c.depends[c.joints.index("r_knee")])} == {"RKNE"}
    assert not {"RSHN", "LSHN"} & {d.labels[i].split(":")[1] for i in c.used}


def test_dependencies_reach_through_chained_virtual_markers():
    d = markers("hamner-subject04/run200.trc")
    c = load_markerset("hamner").compile(d.labels)
    knee = c.joints.index("r_knee")
    deps = {d.labels[i] for i in np.flatnonzero(c.depends[knee])}
    assert deps == {"RTH1", "RTH2", "RTH3", "RASI", "LASI", "RPSI", "LPSI"}
    assert "LMT5" not in {d.labels[i] for i in c.used}
