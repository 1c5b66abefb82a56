"""Session configs: the shipped ones parse, keys are strict, relative paths resolve."""

from __future__ import annotations


import pytest

from coach_live.errors import ConfigError
from coach_live.paths import configs_dir
from coach_live.runtime.security import SecurityError, generate_keys
from coach_live.runtime.session_config import DEFAULT_ENDPOINTS, load_session_config


@pytest.mark.parametrize("path", sorted((configs_dir() / "sessions").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_session_configs_parse(path):
    cfg = load_session_config(path)
    assert cfg.name and set(cfg.endpoints) == set(DEFAULT_ENDPOINTS)


def test_three_athletes_config_maps_each_performer():
    from pathlib import Path

    from coach_live.paths import bundled_data_dir

    cfg = load_session_config(configs_dir() / "sessions" / "three_athletes.toml")
    trial = (bundled_data_dir() / "cmu_02_05.c3d").resolve()
    dribble = (Path(__file__).parent / "data/optical/cmu/cmu_dribble_shoot_basketball.c3d").resolve()
    assert Path(cfg.expert).resolve() == trial                      # p1 and p3
    assert {pid: Path(e).resolve() for pid, e in cfg.performers.items()} == {"p2": dribble}
    assert cfg.engine_config().level == "segment"
    assert [(d.kind, d.performer, d.required, d.simulator.recording.resolve()) for d in cfg.drivers] == [
        ("natnet", "p1", True, trial), ("natnet", "p2", True, dribble), ("natnet", "p3", False, trial)]


def test_wrong_keys_name_the_closest_valid_one(tmp_path):
    for text, hint in [("[endpoint]\n", "endpoints"), ("[endpoints]\nframe = 'x'\n", "frames"),
                       ("[performers.p1]\nexpart = 'DJ1'\n", "expert"),
                       ("[engine.settings]\nsensitivity = 1\n", "sensitivity_m")]:
        p = tmp_path / "c.toml"
        p.write_text(text)
        with pytest.raises(ConfigError, match=hint):
            load_session_config(p).engine_config()


def test_keys_dir_is_relative_to_the_config_and_checked(tmp_path):
    p = tmp_path / "lab.toml"
    p.write_text("[security]\nkeys_dir = 'keys'\n")
    cfg = load_session_config(p)
    assert cfg.keys_dir == tmp_path / "keys"
    with pytest.raises(SecurityError, match="keys generate"):
        cfg.server_keys()
    generate_keys(tmp_path / "keys")
    assert cfg.server_keys().public == cfg.client_keys().server_public
    assert load_session_config(None).keys_dir is None and load_session_config(None).server_keys() is None
    ex = tmp_path / "dj1.npz"
    ex.write_bytes(b"")
    p.write_text("[performers.p1]\nexpert = 'dj1.npz'\n[performers.p2]\nexpert = 'DJ2'\n")
    assert load_session_config(p).performers == {"p1": str(ex), "p2": "DJ2"}


def test_performer_placement_is_parsed_and_checked(tmp_path):
    p = tmp_path / "lab.toml"
    p.write_text("[performers.p1]\nexpert = 'DJ2'\nplacement = 'once'\n[performers.p2]\nplacement = 'per_frame'\n")
    cfg = load_session_config(p)
    assert cfg.placements == {"p1": "once", "p2": "per_frame"} and cfg.performers == {"p1": "DJ2"}
    p.write_text("[performers.p1]\nplacement = 'each'\n")
    with pytest.raises(ConfigError, match="placement 'each' in \\[performers.p1\\].*once, per_frame, none"):
        load_session_config(p)
    p.write_text("[performers.p1]\n")
    with pytest.raises(ConfigError, match="has no 'expert'"):
        load_session_config(p)


def test_engine_limits_come_from_the_session_config(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text("[engine.limits]\nmax_performers = 3\nmax_time_gap_s = 0.5\n")
    limits = load_session_config(cfg).engine_limits
    assert (limits.max_performers, limits.max_time_gap_s, limits.clock_back_tolerance_s) == (3, 0.5, 0.1)
    cfg.write_text("[engine.limits]\nmax_performer = 3\n")
    with pytest.raises(ConfigError, match="unknown key 'max_performer'.*did you mean 'max_performers'"):
        load_session_config(cfg)
    cfg.write_text("[engine.limits]\nmax_time_gap_s = -1\n")
    with pytest.raises(ConfigError, match=r"max_time_gap_s must be a positive number of seconds.*\[engine.limits\]"):
        load_session_config(cfg)


def test_the_stale_limit_comes_from_the_session_config(tmp_path):
    """``[engine] stale_after_s``: seconds (0: never drop late feedback), the engine's 0.25 s
    when absent; a negative, infinite, boolean or string value is one line naming the key;
    ``--stale-after`` beats it (and 0 there too means no limit)."""
    from coach_live.cli.engine import _stale_limit
    from coach_live.runtime.engine_proc import STALE_AFTER_S

    cfg = tmp_path / "s.toml"
    assert load_session_config(None).stale_after_s is None
    for text, seconds in (("0", 0.0), ("0.5", 0.5), ("2", 2.0)):
        cfg.write_text(f"[engine]\nstale_after_s = {text}\n")
        assert load_session_config(cfg).stale_after_s == seconds
    for bad in ("-1", "inf", "true", '"0.5"'):
        cfg.write_text(f"[engine]\nstale_after_s = {bad}\n")
        with pytest.raises(ConfigError, match=r"^'stale_after_s' in \[engine\] of .* must be a number of seconds, "
                                              r"0 for never dropping late feedback, not "):
            load_session_config(cfg)
    assert (_stale_limit(None), _stale_limit(0.0), _stale_limit(0.5)) == (STALE_AFTER_S, None, 0.5)


def test_capture_buffer_comes_from_the_session_config_and_reaches_the_engine(tmp_path):
    cfg = tmp_path / "s.toml"
    assert load_session_config(None).capture_s is None           # the engine's default applies
    cfg.write_text("[engine]\ncapture_s = 30\n")
    assert load_session_config(cfg).capture_s == 30.0
    for bad in ("0", "-5", "true", '"60"'):
        cfg.write_text(f"[engine]\ncapture_s = {bad}\n")
        with pytest.raises(ConfigError, match=r"'capture_s' in \[engine\].*positive number of seconds"):
            load_session_config(cfg)
    from coach_live.cli import build_parser
    from coach_live.cli.engine import _capture_seconds
    from coach_live.engine.capture import CAPTURE_S

    args = build_parser().parse_args(["engine", "--capture-s", "15"])
    assert _capture_seconds(args.capture_s) == 15.0 and _capture_seconds(None) == CAPTURE_S
