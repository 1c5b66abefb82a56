"""Marker sets: TOML files that say how each joint centre is computed from labelled markers.

A set (``configs/markersets/<name>.toml``) has a ``name``, a ``description``, a
``hip_joint_centres`` note, optional ``[virtual]`` markers (computed first, in file order) and
``[joints]``.  Each joint or virtual marker is one of

- ``"LKNE"`` — a single marker;
- ``["LFLE", "LFME"]`` — the mean of the markers (the midpoint of a lateral/medial pair);
- ``{ weights = { C7 = 0.5, CLAV = 0.5 } }`` — a weighted combination;
- ``{ harrington = { side = "r", rasis = "RASI", lasis = "LASI", psis = ["RPSI", "LPSI"] } }`` —
  a hip joint centre by the Harrington et al. (2007) regression from pelvis width and depth
  (virtual markers only).

``optional = ["r_hand", ...]`` lists joints dropped (not an error) when their markers are absent.
An optional ``[implement]`` table names a held implement (a club, a bat) and its two ends, each
defined like a joint: ``name = "club"``, ``grip`` (the end the hands hold, or the markers nearest
it) and ``tip`` (the far end).  It never changes the joints; :meth:`MarkerSet.implement_track`
gives its end points where a file has its markers (the viewer draws it as a shaft).
``up = "Y"`` names the vertical axis of the lab that uses the set, for files that state none and
whose pose cannot tell it (upper-body-only sets: a racing wheelchair athlete lies nearly flat).
A set label matches a file label exactly, case-insensitively, or as the part after a subject
prefix (``LFHD`` matches ``Subject:LFHD``).

:meth:`MarkerSet.compile` resolves the labels once and returns a :class:`CompiledMarkerSet`
whose :meth:`~CompiledMarkerSet.apply` is a weight-matrix product (plus the few non-linear
virtual markers), cheap enough for a driver to call per frame.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .config import check_keys, load_toml
from .errors import ConfigError, MarkerSetError
from .model import JOINTS
from .paths import configs_dir

_TOP_KEYS = frozenset({"name", "description", "hip_joint_centres", "source", "virtual", "joints", "optional", "up",
                       "implement"})
#: The ends of an ``[implement]``, in the order :meth:`MarkerSet.implement_track` returns them.
IMPLEMENT_ENDS = ("grip", "tip")
_UNNAMED = re.compile(r"^(\*\d+|marker[_ ]?\d+|unlabeled.*|unlabelled.*|uname\*?\d+|\d+|m\d+)$", re.I)


def markersets_dir() -> Path:
    """Folder of the shipped marker sets."""
    return configs_dir() / "markersets"


def available_markersets() -> list[str]:
    """Names of the shipped marker sets."""
    return sorted(p.stem for p in markersets_dir().glob("*.toml"))


def _norm_spec(spec: Any, where: str, allow_harrington: bool) -> tuple[str, Any]:
    """Check one definition; return ('linear', {label: weight}) or ('harrington', {...})."""
    if isinstance(spec, str):
        return "linear", {spec: 1.0}
    if isinstance(spec, list):
        if not spec or not all(isinstance(s, str) for s in spec):
            raise MarkerSetError(f"{where}: a list must hold one or more marker names")
        w = 1.0 / len(spec)
        out: dict[str, float] = {}
        for s in spec:
            out[s] = out.get(s, 0.0) + w
        return "linear", out
    if isinstance(spec, dict) and len(spec) == 1 and "weights" in spec:
        weights = spec["weights"]
        if (not isinstance(weights, dict) or not weights
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in weights.values())):
            raise MarkerSetError(f"{where}: 'weights' must map marker names to numbers")
        total = float(sum(weights.values()))
        if abs(total - 1.0) > 1e-9:
            raise MarkerSetError(f"{where}: weights sum to {total:g}; they must sum to 1 so the point "
                                 "does not depend on where the origin is")
        return "linear", {str(k): float(v) for k, v in weights.items()}
    if isinstance(spec, dict) and len(spec) == 1 and "harrington" in spec and allow_harrington:
        h = spec["harrington"]
        try:
            check_keys(h, {"side", "rasis", "lasis", "psis"}, where)
        except ConfigError as exc:
            raise MarkerSetError(str(exc)) from None
        if h.get("side") not in ("r", "l") or not isinstance(h.get("rasis"), str) \
                or not isinstance(h.get("lasis"), str):
            raise MarkerSetError(f"{where}: harrington needs side = 'r'|'l', rasis and lasis marker names")
        psis = h.get("psis")
        psis = [psis] if isinstance(psis, str) else psis
        if not isinstance(psis, list) or not psis or not all(isinstance(s, str) for s in psis):
            raise MarkerSetError(f"{where}: harrington needs psis = one marker name or a list")
        return "harrington", {"side": h["side"], "rasis": h["rasis"], "lasis": h["lasis"], "psis": psis}
    kinds = "a marker name, a list of names, { weights = {...} }"
    if allow_harrington:
        kinds += " or { harrington = {...} }"
    raise MarkerSetError(f"{where}: cannot understand {spec!r}; use {kinds}")


def _label_keys(labels: Sequence[str]) -> tuple[list[str], list[str]]:
    """The labels lower-cased, and their parts after any subject prefix (what :func:`_resolve` compares)."""
    return [s.lower() for s in labels], [s.rsplit(":", 1)[-1].lower() for s in labels]


def _resolve(name: str, labels: Sequence[str], lower: list[str], tails: list[str]) -> list[int]:
    """Indices of the file labels that ``name`` matches (exact, then case-insensitive, then after a prefix)."""
    exact = [i for i, s in enumerate(labels) if s == name]
    if exact:
        return exact
    n = name.lower()
    same = [i for i, s in enumerate(lower) if s == n]
    if same:
        return same
    return [i for i, s in enumerate(tails) if s == n]


def harrington_hjc(rasis: np.ndarray, lasis: np.ndarray, mid_psis: np.ndarray, side: str) -> np.ndarray:
    """Hip joint centre (..., 3) in metres by Harrington et al. (2007), J Biomech 40:595-602.

    Pelvis frame: origin at mid-ASIS, Z to the right ASIS, X anterior (from mid-PSIS, made
    orthogonal to Z), Y = Z × X superior.  With pelvis width PW (ASIS–ASIS) and depth PD
    (mid-ASIS to mid-PSIS): x = -0.24 PD - 9.9 mm, y = -0.30 PW - 10.9 mm, z = ±(0.33 PW + 7.3 mm).
    """
    origin = 0.5 * (rasis + lasis)
    zv = rasis - lasis
    pw = np.linalg.norm(zv, axis=-1, keepdims=True)
    z = zv / np.where(pw > 0, pw, 1.0)
    a = origin - mid_psis
    pd = np.linalg.norm(a, axis=-1, keepdims=True)
    xv = a - np.sum(a * z, axis=-1, keepdims=True) * z
    x = xv / np.maximum(np.linalg.norm(xv, axis=-1, keepdims=True), 1e-12)
    y = np.cross(z, x)
    s = 1.0 if side == "r" else -1.0
    return origin + (-0.24 * pd - 0.0099) * x + (-0.30 * pw - 0.0109) * y + s * (0.33 * pw + 0.0073) * z


@dataclass
class CompiledMarkerSet:
    """A marker set bound to one file's label order.

    The basis is the M file markers followed by K non-linear (harrington) virtual markers;
    ``weights`` (J, M+K) maps it to joints, and a joint is valid when every basis column with a
    non-zero weight is valid (a harrington column is valid when its inputs are).  ``depends``
    (J, M) says which file markers each joint is computed from; ``used`` lists those markers.
    """

    name: str
    joints: tuple[str, ...]
    labels: tuple[str, ...]
    weights: np.ndarray
    used: tuple[int, ...]
    depends: np.ndarray
    _virtual: list[tuple[np.ndarray, str]] = field(default_factory=list, repr=False)

    def apply(self, points: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and validity from marker ``points`` (…, M, 3) and ``valid`` (…, M).

        Works on one frame ((M, 3), (M,)) or many ((T, M, 3), (T, M)); invalid joints hold NaN.
        """
        pts = np.asarray(points, dtype=np.float64)
        m = len(self.labels)
        if pts.shape[-2:] != (m, 3):
            raise MarkerSetError(f"marker set '{self.name}' was compiled for {m} markers, got points of "
                                 f"shape {pts.shape}; compile it again for this label list")
        ok = np.asarray(valid, dtype=bool) & np.isfinite(pts).all(axis=-1)
        lead = pts.shape[:-2]
        k = len(self._virtual)
        basis = np.zeros(lead + (m + k, 3))
        basis[..., :m, :] = np.where(ok[..., None], pts, 0.0)
        bad = np.zeros(lead + (m + k,), dtype=bool)
        bad[..., :m] = ~ok
        for i, (inputs, side) in enumerate(self._virtual):
            ins = np.einsum("km,...md->...kd", inputs, basis)
            col_bad = (bad[..., None, :] & (inputs != 0)).any(axis=(-1, -2))
            new = harrington_hjc(ins[..., 0, :], ins[..., 1, :], ins[..., 2, :], side)
            basis[..., m + i, :] = np.where(col_bad[..., None], 0.0, new)
            bad[..., m + i] = col_bad
        pos = np.einsum("jm,...md->...jd", self.weights, basis)
        jok = ~(bad[..., None, :] & (self.weights != 0)).any(axis=-1)
        return np.where(jok[..., None], pos, np.nan), jok


@dataclass
class MarkerSet:
    """One marker-set definition (see the module docstring for the TOML format)."""

    name: str
    description: str
    joints: dict[str, tuple[str, Any]]
    virtual: dict[str, tuple[str, Any]] = field(default_factory=dict)
    optional: frozenset[str] = frozenset()
    hip_joint_centres: str = ""
    up: str | None = None
    path: Path | None = None
    #: (name, {end: definition}) of the held implement, or None (see the module docstring)
    implement: tuple[str, dict[str, tuple[str, Any]]] | None = None

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str, path: Path | None = None) -> "MarkerSet":
        """Build and check a set from parsed TOML; MarkerSetError names the bad entry."""
        try:
            check_keys(data, _TOP_KEYS, where)
            check_keys(data.get("joints", {}), set(JOINTS), f"{where} [joints]")
        except ConfigError as exc:
            raise MarkerSetError(str(exc)) from None
        if not isinstance(data.get("name"), str) or not data.get("joints"):
            raise MarkerSetError(f"{where}: a marker set needs a 'name' and a [joints] table")
        virtual = {str(k): _norm_spec(v, f"{where} [virtual] {k}", True)
                   for k, v in data.get("virtual", {}).items()}
        order = list(virtual)
        for i, (name, spec) in enumerate(virtual.items()):
            later = [n for n in cls._spec_names(spec) if n in order[i:]]
            if later:
                raise MarkerSetError(f"{where} [virtual] {name}: uses {', '.join(later)}, which is not defined "
                                     "before it; define virtual markers before they are used")
        joints = {j: _norm_spec(data["joints"][j], f"{where} [joints] {j}", False)
                  for j in JOINTS if j in data["joints"]}
        optional = data.get("optional", [])
        bad = [j for j in optional if j not in joints]
        if bad:
            raise MarkerSetError(f"{where}: optional names {bad} are not joints of this set")
        up = data.get("up")
        if up is not None and str(up).strip().lstrip("+-").upper() not in ("X", "Y", "Z"):
            raise MarkerSetError(f"{where}: up = {up!r}; use X, Y, Z, -X, -Y or -Z")
        return cls(name=data["name"], description=str(data.get("description", "")), joints=joints,
                   virtual=virtual, optional=frozenset(optional),
                   hip_joint_centres=str(data.get("hip_joint_centres", "")),
                   up=str(up) if up is not None else None, path=path,
                   implement=cls._implement(data.get("implement"), f"{where} [implement]"))

    @staticmethod
    def _implement(table: Any, where: str) -> tuple[str, dict[str, tuple[str, Any]]] | None:
        """The checked ``[implement]`` table, or None without one."""
        if table is None:
            return None
        if not isinstance(table, dict):
            raise MarkerSetError(f"{where}: must be a table with name, grip and tip")
        try:
            check_keys(table, {"name", *IMPLEMENT_ENDS}, where)
        except ConfigError as exc:
            raise MarkerSetError(str(exc)) from None
        if not isinstance(table.get("name"), str) or not all(e in table for e in IMPLEMENT_ENDS):
            raise MarkerSetError(f"{where}: needs a name and the markers of both ends, grip and tip")
        return table["name"], {e: _norm_spec(table[e], f"{where} {e}", False) for e in IMPLEMENT_ENDS}

    def implement_track(self, labels: Sequence[str], points: np.ndarray,
                        valid: np.ndarray) -> tuple[str, np.ndarray, np.ndarray] | None:
        """(name, (T, 2, 3) grip and tip, (T, 2) valid) of the set's implement from markers
        ``points`` (T, M, 3) with ``valid`` (T, M) labelled ``labels``; None when the set has no
        implement or the file lacks (or doubles) one of its markers.  An end is valid where all
        its markers are."""
        if self.implement is None:
            return None
        lower, tails = _label_keys(labels)
        name, ends = self.implement
        pts = np.zeros((len(points), len(IMPLEMENT_ENDS), 3))
        ok = np.ones((len(points), len(IMPLEMENT_ENDS)), dtype=bool)
        for e, end in enumerate(IMPLEMENT_ENDS):
            for label, weight in ends[end][1].items():
                hits = _resolve(label, labels, lower, tails)
                if len(hits) != 1:
                    return None
                pts[:, e] += weight * points[:, hits[0]]
                ok[:, e] &= valid[:, hits[0]]
        pts[~ok] = np.nan
        return name, pts, ok

    def _markers_of(self, spec: tuple[str, Any]) -> list[str]:
        out: list[str] = []
        for n in self._spec_names(spec):
            out.extend(self._markers_of(self.virtual[n]) if n in self.virtual else [n])
        return out

    def required_markers(self) -> list[str]:
        """File labels every non-optional joint needs (what auto-selection matches on)."""
        seen: dict[str, None] = {}
        for j, spec in self.joints.items():
            if j not in self.optional:
                seen.update(dict.fromkeys(self._markers_of(spec)))
        return list(seen)

    def missing(self, labels: Sequence[str]) -> list[str]:
        """Required markers that ``labels`` lacks."""
        lower, tails = _label_keys(labels)
        return [n for n in self.required_markers() if not _resolve(n, labels, lower, tails)]

    def compile(self, labels: Sequence[str]) -> CompiledMarkerSet:
        """Bind the set to a file's labels; MarkerSetError lists missing or ambiguous markers."""
        labels = tuple(labels)
        lower, tails = _label_keys(labels)
        m = len(labels)
        index: dict[str, int] = {}
        missing: list[str] = []
        for name in dict.fromkeys(n for j, s in self.joints.items() for n in self._markers_of(s)):
            hits = _resolve(name, labels, lower, tails)
            if len(hits) > 1:
                raise MarkerSetError(f"marker set '{self.name}': '{name}' matches several labels "
                                     f"({', '.join(labels[i] for i in hits)}); rename them or write a set "
                                     "with the full labels")
            if hits:
                index[name] = hits[0]
            else:
                missing.append(name)
        joints = [j for j in self.joints
                  if not any(n in missing for n in self._markers_of(self.joints[j]))]
        lost = [j for j in self.joints if j not in joints and j not in self.optional]
        if lost or not joints:
            raise MarkerSetError(f"marker set '{self.name}' does not match: missing labels "
                                 f"{', '.join(missing)}; pass a set that fits this file (--markerset)")
        # Basis = the M file markers, then one column per non-linear (harrington) virtual marker.
        needed = {n for j in joints for n in self._spec_names(self.joints[j])}
        for name in reversed(list(self.virtual)):
            if name in needed:
                needed.update(self._spec_names(self.virtual[name]))
        nonlinear = [n for n, (k, _) in self.virtual.items() if k == "harrington" and n in needed]
        size = m + len(nonlinear)
        expansions: dict[str, np.ndarray] = {}

        def vec(name: str) -> np.ndarray:
            if name in expansions:
                return expansions[name]
            v = np.zeros(size)
            v[index[name]] = 1.0
            return v

        ops: list[tuple[np.ndarray, str]] = []
        for name, (kind, body) in self.virtual.items():
            if name not in needed:
                continue
            if kind == "linear":
                expansions[name] = sum((w * vec(n) for n, w in body.items()), np.zeros(size))
            else:
                psis = sum((vec(n) / len(body["psis"]) for n in body["psis"]), np.zeros(size))
                ops.append((np.stack([vec(body["rasis"]), vec(body["lasis"]), psis]), body["side"]))
                v = np.zeros(size)
                v[m + nonlinear.index(name)] = 1.0
                expansions[name] = v
        w = np.zeros((len(joints), size))
        for r, j in enumerate(joints):
            for n, wt in self.joints[j][1].items():
                w[r] += wt * vec(n)
        deps = w != 0
        for k in reversed(range(len(ops))):  # a harrington column depends on its inputs' markers
            deps = deps | (deps[:, m + k, None] & (ops[k][0] != 0).any(axis=0)[None, :])
        deps = deps[:, :m]
        return CompiledMarkerSet(name=self.name, joints=tuple(joints), labels=labels, weights=w,
                                 used=tuple(int(i) for i in np.flatnonzero(deps.any(axis=0))),
                                 depends=deps, _virtual=ops)

    @staticmethod
    def _spec_names(spec: tuple[str, Any]) -> list[str]:
        """The marker (or virtual-marker) names one checked definition reads."""
        kind, body = spec
        return list(body) if kind == "linear" else [body["rasis"], body["lasis"], *body["psis"]]


def load_markerset(name_or_path: str | Path) -> MarkerSet:
    """A shipped set by name (``cmu41``) or a TOML file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        if not p.exists():
            raise MarkerSetError(f"marker-set file '{p}' does not exist; check the path")
    else:
        p = markersets_dir() / f"{name_or_path}.toml"
        if not p.exists():
            names = available_markersets()
            close = difflib.get_close_matches(str(name_or_path), names, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise MarkerSetError(f"unknown marker set '{name_or_path}'; {hint}available: {', '.join(names)}")
    try:
        data = load_toml(p)
    except ConfigError as exc:
        raise MarkerSetError(str(exc)) from None
    return MarkerSet.from_dict(data, f"marker set '{p.name}'", path=p)


def all_markersets() -> list[MarkerSet]:
    """Every shipped set."""
    return [load_markerset(markersets_dir() / f"{n}.toml") for n in available_markersets()]


#: Name of the set :func:`joint_centre_set` builds for files of joint centres.
JOINT_CENTRES = "joint_centres"
#: Label prefixes of the companion points in a comparison export (``coach_live.io.export``).
_EXPORT_PREFIXES = ("expert_", "diff_")


def joint_centre_set(labels: Sequence[str]) -> MarkerSet | None:
    """The identity set for a file of joint centres (a TRC or C3D that coach_live wrote).

    Each joint is the point of its own name.  Only when every label is a joint name, or a
    comparison export's companion of one (``expert_r_knee``, ``diff_r_knee``): a lab's marker
    set that happens to use some joint names (OpenCap's ``r_knee`` is the lateral knee marker)
    never matches, because its other labels are not joint names.
    """
    names = set(JOINTS)
    own = [s for s in labels if s in names]
    companions = all(s in names or (s.startswith(_EXPORT_PREFIXES) and s.split("_", 1)[1] in names)
                     for s in labels)
    if not own or not companions:
        return None
    return MarkerSet(name=JOINT_CENTRES, description="joint centres written by coach_live: each joint is "
                     "the point of its own name", joints={j: ("linear", {j: 1.0}) for j in JOINTS if j in own})


def select_markerset(labels: Sequence[str]) -> MarkerSet:
    """The set that fits ``labels`` best: all its required markers present, most joints.

    A file of joint centres (:func:`joint_centre_set`) maps each joint to itself; otherwise the
    shipped sets compete.  MarkerSetError when the labels are unnamed (``Marker_1``...) or no set
    fits (naming the closest set and the labels it misses).
    """
    labels = tuple(labels)
    if not labels:
        raise MarkerSetError("the file has no labelled markers; it cannot be mapped to joint centres")
    own = joint_centre_set(labels)
    if own is not None:
        return own
    if all(_UNNAMED.match(s.rsplit(":", 1)[-1].strip()) for s in labels):
        shown = ", ".join(labels[:2]) + (f" … {labels[-1]}" if len(labels) > 2 else "")
        raise MarkerSetError(f"the markers are unnamed ({shown}); label them in the capture software, "
                             "or write a marker set for these labels and pass it with --markerset")
    sets = all_markersets()
    if not sets:
        raise MarkerSetError(f"no marker sets found in {markersets_dir()}; reinstall coach_live")
    scored = [(s, s.missing(labels), len(s.required_markers())) for s in sets]
    fits = [(len(s.joints), -n_req, s) for s, miss, n_req in scored if not miss]
    if fits:
        fits.sort(key=lambda t: (t[0], t[1]))
        return fits[-1][2]
    best, miss, n_req = min(scored, key=lambda t: len(t[1]) / max(t[2], 1))
    if len(miss) == n_req:
        shown = ", ".join(labels[:4]) + (" …" if len(labels) > 4 else "")
        raise MarkerSetError(f"no marker set uses these labels ({shown}); shipped sets: "
                             f"{', '.join(s.name for s in sets)}; write a set for them (docs/formats.md) "
                             "and pass it with --markerset")
    raise MarkerSetError(f"no marker set matches the file's labels; closest is '{best.name}', missing "
                         f"{', '.join(miss[:12])}{' …' if len(miss) > 12 else ''}; "
                         "pass --markerset with a set for these labels")


def compile_for_stream(labels: Sequence[str], markerset: str | Path | None = None) -> CompiledMarkerSet:
    """The marker set for a live stream's ``labels`` (named, or chosen from them), bound to their order.

    Labels with a subject prefix (``Subj:LFHD``) are tried bare when the prefixed ones do not fit,
    as long as stripping the prefixes leaves them unique (what NatNet, QTM and LSL drivers meet).
    """
    ms = load_markerset(markerset) if markerset else select_markerset(labels)
    try:
        return ms.compile(labels)
    except MarkerSetError:
        bare = [lab.rsplit(":", 1)[-1] for lab in labels]
        if len(set(bare)) != len(bare):
            raise
        return ms.compile(bare)
