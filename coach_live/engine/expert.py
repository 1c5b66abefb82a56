"""Stored experts: a recording cut and preprocessed once, saved as a versioned ``.npz`` file.

An :class:`Expert` holds what every comparison against it needs, computed by the very code the
learner goes through: the normaliser's reference (bone lengths, calibration pose), the expert's
canonical form (normalised onto itself, then the B-spline at its own rate), its velocity, the
extremum timing profile of the temporal analysis, and the repetition template's lead-in (the
still frames before its motion starts).  Named experts live in
``coach_live.paths.user_data_dir()/experts/NAME.npz``; any path works too.
"""

from __future__ import annotations

import json
import re
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ExpertError
from ..model import Motion
from ..normalize import ExpertReference, expert_reference, leg_chains, leg_length, normalize_motion
from ..paths import user_data_dir
from .config import EngineConfig
from .reps import RestDetector
from .spline import canonical_form
from .temporal import expert_timing_profile

#: Version of the expert file layout; a file with another major version is refused.
EXPERT_VERSION = 1
#: What reading a damaged ``.npz`` raises (a truncated zip is a BadZipFile, not an OSError).
_UNREADABLE = (OSError, ValueError, EOFError, zipfile.BadZipFile)
#: A whole stored name: ``\Z``, not ``$`` (which also matches before a final newline).
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")


def experts_dir() -> Path:
    """Where named experts are stored."""
    return user_data_dir() / "experts"


@dataclass
class Expert:
    """A preprocessed expert motion.  ``motion`` is the canonical form the learner is compared with."""

    name: str
    rate_hz: float
    joints: tuple[str, ...]
    motion: Motion                      # canonical expert: normalised onto itself, B-spline at rate_hz
    velocity: np.ndarray                # (K, J, 3) m/s of the canonical expert
    reference: ExpertReference          # what the learner's normaliser needs
    profile: dict[str, np.ndarray]      # expert extremum sequences (temporal analysis)
    lead_in: int                        # canonical frames before the expert starts moving
    source: Motion                      # the recording as cut (before any processing)
    settings: dict = field(default_factory=dict)   # the engine settings it was built with
    meta: dict = field(default_factory=dict)
    size: np.ndarray | None = None      # (K,) leg length (m) of the recording at each canonical frame

    def __post_init__(self) -> None:
        if self.size is None:                    # files written before the size was stored
            self.size = source_size(self.source, self.rate_hz)

    @property
    def positions(self) -> np.ndarray:
        """(K, J, 3) canonical expert positions."""
        return self.motion.positions

    @property
    def n_frames(self) -> int:
        return self.motion.n_frames

    # --- building ---------------------------------------------------------------------------
    @classmethod
    def build(cls, motion: Motion, name: str, *, start: float | None = None, stop: float | None = None,
              config: EngineConfig | None = None) -> "Expert":
        """Cut ``motion`` to ``start..stop`` (seconds from its first frame) and preprocess it."""
        cfg = config or EngineConfig()
        if motion.n_frames == 0:
            raise ExpertError(f"expert '{name}': the recording has no frames; choose another file")
        t0 = float(motion.times[0])
        cut = motion.slice_time(None if start is None else t0 + start, None if stop is None else t0 + stop)
        if cut.n_frames < 8:
            raise ExpertError(f"expert '{name}': only {cut.n_frames} frames between --from {start} and "
                              f"--to {stop}; choose a longer interval (the recording lasts {motion.duration:.2f} s)")
        if not cut.valid.any(axis=0).all():
            never = [j for j, ok in zip(cut.joints, cut.valid.any(axis=0)) if not ok]
            cut = cut.select([j for j in cut.joints if j not in never])
        if len(cut.joints) < 3:
            raise ExpertError(f"expert '{name}': fewer than 3 usable joints; check the marker set")
        try:
            reference = expert_reference(cut, cut.joints, cfg.calibration_s)
            norm = normalize_motion(cut, cut, calibration_s=cfg.calibration_s,
                                    placement=cfg.placement, retarget=cfg.retarget)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ExpertError(f"expert '{name}': cannot normalise the recording ({exc}); "
                              "it needs a torso (hips and shoulders)") from None
        rate = float(cut.rate_hz)
        tk, pos = canonical_form(norm.times - norm.times[0], norm.positions, rate, norm.valid)
        valid = np.isfinite(pos).all(axis=2)
        pos = _bridge_gaps(tk, pos, valid)
        canon = Motion(times=tk, positions=pos, valid=valid, joints=norm.joints, rate_hz=rate,
                       meta={"performer_id": "expert", "name": name})
        velocity = np.gradient(pos, 1.0 / rate, axis=0) if len(tk) > 1 else np.zeros_like(pos)
        profile = expert_timing_profile(pos, rate, threshold_s=cfg.extremum_threshold_s)
        meta = {"created": time.strftime("%Y-%m-%dT%H:%M:%S"), "from_s": start, "to_s": stop,
                "source": str(motion.meta.get("source", motion.meta.get("path", ""))),
                "source_frames": int(motion.n_frames)}
        return cls(name=name, rate_hz=rate, joints=canon.joints, motion=canon, velocity=velocity,
                   reference=reference, profile=profile, lead_in=lead_in_frames(pos, rate, cfg),
                   source=cut, settings=cfg.to_dict(), meta=meta, size=source_size(cut, rate))

    # --- files --------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the versioned ``.npz`` file (parent folders are created)."""
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_name(p.name + ".npz")
        p.parent.mkdir(parents=True, exist_ok=True)
        arrays = {
            "expert_version": np.array(EXPERT_VERSION), "name": np.array(self.name),
            "rate_hz": np.array(self.rate_hz), "joints": np.array(self.joints),
            "times": self.motion.times, "positions": self.motion.positions, "valid": self.motion.valid,
            "velocity": self.velocity, "lead_in": np.array(self.lead_in), "size": self.size,
            "source_times": self.source.times, "source_positions": self.source.positions,
            "source_valid": self.source.valid, "source_joints": np.array(self.source.joints),
            "source_rate_hz": np.array(self.source.rate_hz),
            "settings_json": np.array(json.dumps(self.settings)), "meta_json": np.array(json.dumps(self.meta)),
        }
        arrays.update(self.reference.as_arrays("ref_"))
        arrays.update({f"profile_{k}": np.asarray(v) for k, v in self.profile.items()})
        tmp = p.with_name(p.name + ".tmp.npz")
        np.savez(tmp, **arrays)
        tmp.replace(p)
        return p

    @classmethod
    def load(cls, path: str | Path) -> "Expert":
        """Read an expert file; a corrupt file or unknown version is an ExpertError."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise ExpertError(f"expert file '{p}' does not exist; check the path or 'coach-live expert list'") from None
        except _UNREADABLE as exc:
            raise ExpertError(f"expert file '{p}' is corrupt ({exc}); rebuild it with 'coach-live expert add'") from None
        if "expert_version" not in data:
            raise ExpertError(f"'{p}' is not a coach_live expert file; build one with 'coach-live expert add'")
        version = int(data["expert_version"])
        if version != EXPERT_VERSION:
            raise ExpertError(f"expert file '{p}' has version {version}, this coach_live reads version "
                              f"{EXPERT_VERSION}; rebuild it with 'coach-live expert add'")
        try:
            rate = float(data["rate_hz"])
            joints = tuple(str(j) for j in data["joints"])
            name = str(data["name"])
            motion = Motion(times=data["times"], positions=data["positions"], valid=data["valid"],
                            joints=joints, rate_hz=rate, meta={"performer_id": "expert", "name": name})
            source = Motion(times=data["source_times"], positions=data["source_positions"],
                            valid=data["source_valid"], joints=tuple(str(j) for j in data["source_joints"]),
                            rate_hz=float(data["source_rate_hz"]))
            profile = {k[len("profile_"):]: v for k, v in data.items() if k.startswith("profile_")}
            return cls(name=name, rate_hz=rate, joints=joints, motion=motion, velocity=data["velocity"],
                       reference=ExpertReference.from_arrays(data, "ref_"), profile=profile,
                       lead_in=int(data["lead_in"]), source=source,
                       settings=json.loads(str(data["settings_json"])), meta=json.loads(str(data["meta_json"])),
                       size=np.asarray(data["size"], dtype=np.float64) if "size" in data else None)
        except (KeyError, ValueError) as exc:
            raise ExpertError(f"expert file '{p}' is incomplete ({exc}); rebuild it with 'coach-live expert add'") from None

    def describe(self) -> dict:
        """A short JSON-able description (``coach-live expert show``)."""
        return {"name": self.name, "version": EXPERT_VERSION, "rate_hz": self.rate_hz,
                "frames": self.n_frames, "duration_s": round(self.motion.duration, 6),
                "joints": list(self.joints), "lead_in_frames": self.lead_in,
                "profile_signals": len(self.profile["offsets"]) - 1,
                "profile_events": int(len(self.profile["event_signal"])), **self.meta}


def source_size(source: Motion, rate_hz: float) -> np.ndarray:
    """The recording's raw :func:`~coach_live.normalize.leg_length` (before retargeting makes it
    the median) at each canonical frame, through the same B-spline as the poses (and as the
    learner's own leg length in the comparator, so a recording and its cut agree exactly): the
    expert side of the body-size ratio by which the learner's path is scaled.  Gaps are
    bridged linearly; NaN throughout without legs."""
    chains = leg_chains(source.joints)
    if not source.n_frames:
        return np.empty(0)
    valid = source.valid & np.isfinite(source.positions).all(axis=2)
    size = leg_length(source.positions, valid, chains) if len(chains) else np.full(source.n_frames, np.nan)
    tk, sz = canonical_form(source.times - source.times[0], size[:, None], rate_hz)
    sz = sz[:, 0]
    ok = np.isfinite(sz)
    if not ok.any():
        return np.full(len(tk), np.nan)
    return np.where(ok, sz, np.interp(tk, tk[ok], sz[ok]))


def _bridge_gaps(times: np.ndarray, pos: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Positions with each joint's missing frames linearly interpolated from its valid ones, so
    the expert has a pose at every frame (``valid`` keeps saying which were measured)."""
    if valid.all():
        return pos
    out = pos.copy()
    for j in np.nonzero(~valid.all(axis=0))[0]:
        ok = valid[:, j]
        for c in range(3):
            out[~ok, j, c] = np.interp(times[~ok], times[ok], pos[ok, j, c])
    return out


def lead_in_frames(positions: np.ndarray, rate_hz: float, cfg: EngineConfig) -> int:
    """Frames before the expert first leaves rest (0 when it never rests at its start)."""
    det = RestDetector(rate_hz, speed_mps=cfg.rest_speed_mps, rest_s=cfg.rest_s)
    seen = False
    for k, x in enumerate(positions):
        rest = det.update(x)[0]
        seen = seen or rest
        if seen and not rest:
            return max(k - 1, 0)
        if not seen and k >= det.frames + 1:
            return 0
    return 0


def check_name(name: str) -> str:
    """A stored expert's name: letters, digits, ``_ . -`` (it becomes a file name).  The whole
    string must match: ``re.match`` with ``$`` would accept a trailing newline."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ExpertError(f"invalid expert name {name!r}; use letters, digits, '_', '.' or '-' (max 64)")
    return name


def stored_path(name: str) -> Path:
    """The file of stored expert ``name`` (the name is checked first)."""
    return experts_dir() / f"{check_name(name)}.npz"


def list_experts() -> list[str]:
    """Names of the stored experts, sorted."""
    d = experts_dir()
    return sorted(p.stem for p in d.glob("*.npz")) if d.is_dir() else []


def store(expert: Expert, *, overwrite: bool = False) -> Path:
    """Save under its name in the experts folder."""
    p = stored_path(expert.name)
    if p.exists() and not overwrite:
        raise ExpertError(f"an expert named '{expert.name}' already exists; remove it first or pass --force")
    return expert.save(p)


def remove(name: str) -> None:
    """Delete stored expert ``name``; an unknown name is an ExpertError listing the stored ones."""
    p = stored_path(name)
    if not p.exists():
        raise ExpertError(f"no stored expert named '{name}'; stored: {', '.join(list_experts()) or 'none'}")
    p.unlink()


def _is_expert_file(p: Path) -> bool:
    """Whether ``.npz`` file ``p`` is an expert file.  One numpy cannot read counts as one, so
    :meth:`Expert.load` turns it into a one-line 'corrupt' error instead of a traceback."""
    try:
        with np.load(p, allow_pickle=False) as z:
            return "expert_version" in z.files
    except _UNREADABLE:
        return True


def resolve_expert(name_or_path: str | Path, config: EngineConfig | None = None) -> Expert:
    """A stored name, an expert ``.npz`` file, or any recording ``load_motion`` reads (built on the fly)."""
    s = str(name_or_path)
    p = Path(s)
    if p.is_file():
        if p.suffix == ".npz" and _is_expert_file(p):
            return Expert.load(p)
        from ..io import load_motion
        return Expert.build(load_motion(p), p.stem, config=config)
    if _NAME.match(s) and stored_path(s).exists():
        return Expert.load(stored_path(s))
    if any(ch in s for ch in "/\\") or p.suffix:
        raise ExpertError(f"expert file '{s}' does not exist; check the path")
    stored = list_experts()
    raise ExpertError(f"no stored expert named '{s}'; stored: {', '.join(stored) or 'none'} "
                      "(add one with 'coach-live expert add FILE --name NAME')")
