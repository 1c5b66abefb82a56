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
    cfg = load_session_config(configs_dir() / "sessions" / "three_athletes.toml")
    assert cfg.performers == {"p1": "DJ1", "p2": "DJ2", "p3": "squats1"} and cfg.expert == "DJ1"
    assert cfg.engine_config().level == "segment"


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
