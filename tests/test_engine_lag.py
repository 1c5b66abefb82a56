"""The fixed lag as a per-session setting: ``[engine] lag``, ``coach-live engine --lag`` and what
the lag means (docs/latency.md).  Live == offline at a lag other than the default is pinned in
tests/test_runtime_engine.py."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine.align import OnlineAligner, offline_path
from coach_live.engine.comparator import Comparator
from coach_live.engine.config import EngineConfig
from coach_live.errors import ConfigError
from coach_live.runtime.session_config import MAX_LAG, load_session_config
from _runtime_util import cmu_expert, control, finish, ipc, start, stop, wait_for


def _config(tmp_path, text: str):
    path = tmp_path / "lab.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------------- the session config


@pytest.mark.parametrize("lag", [0, 3, MAX_LAG])
def test_engine_lag_key_sets_the_comparators_lag(tmp_path, lag):
    cfg = load_session_config(_config(tmp_path, f'[engine]\nlag = {lag}\n[engine.settings]\nlevel = "segment"\n'))
    assert cfg.lag == lag
    config = cfg.engine_config()
    assert (config.lag, config.level) == (lag, "segment")       # the key joins [engine.settings]
    assert load_session_config(_config(tmp_path, f"[engine]\nlag = {lag}\n")).engine_config() == EngineConfig(lag=lag)


def test_without_the_key_the_lag_is_the_default_three():
    assert MAX_LAG == 30
    assert load_session_config(None).lag is None and load_session_config(None).engine_config() is None
    assert EngineConfig().lag == 3


@pytest.mark.parametrize("value", ["-1", "1.5", "true", '"3"', str(MAX_LAG + 1)])
def test_a_lag_that_is_no_whole_number_of_frames_in_range_is_a_one_line_error(tmp_path, value):
    path = _config(tmp_path, f"[engine]\nlag = {value}\n")
    with pytest.raises(ConfigError) as info:
        load_session_config(path)
    shown = {"true": "True", '"3"': "'3'"}.get(value, value)
    assert str(info.value) == (f"'lag' in [engine] of session config '{path}' must be a whole number of frames "
                               f"from 0 to 30 (docs/latency.md), not {shown}")


def test_the_lag_given_in_engine_and_in_its_settings_is_refused(tmp_path):
    path = _config(tmp_path, "[engine]\nlag = 2\n[engine.settings]\nlag = 5\n")
    with pytest.raises(ConfigError, match=r"^'lag' is set in both \[engine\] and \[engine.settings\] of "):
        load_session_config(path)


def test_engine_settings_lag_keeps_working_within_the_live_limit(tmp_path):
    assert load_session_config(_config(tmp_path, "[engine.settings]\nlag = 4\n")).engine_config().lag == 4
    path = _config(tmp_path, f"[engine.settings]\nlag = {MAX_LAG + 1}\n")
    with pytest.raises(ConfigError, match=r"^'lag' in \[engine.settings\] of .* from 0 to 30 .*, not 31$"):
        load_session_config(path)


def test_engine_lag_flag_out_of_range_is_one_line_and_no_traceback(tmp_path):
    proc = start("engine", "--expert", str(tmp_path / "no-such-expert.npz"), "--lag", "-1")
    out, err = finish(proc)
    assert proc.returncode == 2 and out == ""
    assert err == ("coach-live engine: error: --lag must be a whole number of frames from 0 to 30 "
                   "(docs/latency.md), not -1\n")


def test_the_engine_the_session_starts_takes_the_lag_from_the_config(tmp_path):
    """What the session supervisor starts (``coach-live engine --config FILE``) takes ``[engine]
    lag``, says it when it is up and reports it in its status's settings (which ``expert add
    --from-session`` reads back as an EngineConfig)."""
    expert = cmu_expert(1, tmp_path / "cmu1.npz")
    eps = {k: ipc(tmp_path, k) for k in ("frames", "feedback", "control")}
    path = _config(tmp_path, f'[endpoints]\nframes = "{eps["frames"]}"\nfeedback = "{eps["feedback"]}"\n'
                             f'control = "{eps["control"]}"\n[engine]\nexpert = "{expert}"\nlag = 5\n'
                             'stale_after_s = 0.5\n')
    proc = start("engine", "--config", str(path))
    try:
        stats = wait_for(lambda: proc.poll() is not None or _stats(eps["control"]), 60)
        assert proc.poll() is None, proc.communicate()
        assert EngineConfig.from_dict(stats["settings"]) == EngineConfig(lag=5)
        assert stats["stale_after_ms"] == 500.0     # [engine] stale_after_s reaches the engine too
    finally:
        out, _ = stop(proc)
    assert out.splitlines()[0].endswith(", lag 5 frames")


def test_the_lag_flag_beats_the_config_file(tmp_path):
    from coach_live.cli.engine import _engine_config

    cfg = load_session_config(_config(tmp_path, '[engine]\nlag = 5\n[engine.settings]\nlevel = "limb"\n'))
    assert _engine_config(cfg, None) == EngineConfig(lag=5, level="limb")
    assert _engine_config(cfg, 0) == EngineConfig(lag=0, level="limb")
    assert _engine_config(load_session_config(None), 8) == EngineConfig(lag=8)
    assert _engine_config(load_session_config(None), None) == EngineConfig()


def _stats(endpoint: str) -> dict | None:
    try:
        reply = control(endpoint, {"cmd": "stats"}, timeout_s=0.5)
    except TimeoutError:
        return None
    return reply["stats"] if reply["ok"] else None


# ---------------------------------------------------------------------- what the lag means

#: One joint on the x axis (metres): expert frames 0..4, and a learner of three frames.
EXPERT_X = (0.0, 1.0, 2.0, 3.0, 10.0)
LEARNER_X = (0.0, 1.4, 10.0)


def _poses(xs) -> np.ndarray:
    return np.array([[[x, 0.0, 0.0]] for x in xs])


def _aligner(lag: int) -> OnlineAligner:
    return OnlineAligner(_poses(EXPERT_X), band=len(EXPERT_X), loss="squared", lag=lag)


def test_lag_zero_reports_the_greedy_frame_and_a_lag_the_backtracked_one():
    """Squared cost, unit step weights, closed begin (frame 0 on expert frame 0).

    Learner frame 1 (x = 1.4) can reach expert frames 0, 1, 2 (the expert advances 0, 1 or 2):
    costs (1.4−0)² = 1.96, (1.4−1)² = 0.16, (1.4−2)² = 0.36, so the live (greedy) match is
    expert frame 1.  Learner frame 2 (x = 10) is expert frame 4 exactly (cost 0), reachable only
    from frame 2 or 3 (3 is not reachable at frame 1): D₂[4] = 0 + D₁[2] = 0.36, while
    D₂[3] = 49 + 0.16, D₂[2] = 64 + 0.16.  The best path ending at frame 2 is 0 → 2 → 4, so
    frame 1's match is expert frame 2 once frame 2 is seen: a lag of 1 or more reports 2,
    lag 0 the greedy 1.  The offline optimal path (``offline_path``) is 0, 2, 4 as well.
    """
    costs = (np.array(LEARNER_X)[:, None] - np.array(EXPERT_X)[None, :]) ** 2
    assert list(offline_path(costs)[0]) == [0, 2, 4]
    for lag, expected in ((0, [0, 1, 4]), (1, [0, 2, 4]), (2, [0, 2, 4]), (3, [0, 2, 4])):
        aligner = _aligner(lag)
        matches = [m for x in _poses(LEARNER_X) for m in aligner.update(x)] + aligner.finish()
        assert [m.frame for m in matches] == [0, 1, 2], lag
        assert [m.expert_frame for m in matches] == expected, lag


@pytest.mark.parametrize("lag", [0, 1, 2, 3])
def test_the_first_lag_frames_produce_no_match_the_end_flushes_them(lag):
    """Per learner frame, the matches it releases: none for the first ``lag`` frames (the
    delay), then one each; ``finish`` releases the ``lag`` frames still held."""
    expert = _poses(np.arange(12) * 0.1)
    aligner = OnlineAligner(expert, band=12, loss="squared", lag=lag)
    counts = [len(aligner.update(x)) for x in _poses(np.arange(8) * 0.1)]
    assert counts == [0] * lag + [1] * (8 - lag)
    assert len(aligner.finish()) == lag


def test_the_session_lag_reaches_the_comparators_aligner(tmp_path):
    from _bundled import cmu_02_05
    from coach_live.engine.expert import Expert

    expert = Expert.build(cmu_02_05(), "cmu", start=0.75, stop=2.25)
    cfg = load_session_config(_config(tmp_path, "[engine]\nlag = 7\n"))
    assert Comparator(expert, cfg.engine_config()).aligner.lag == 7
