"""StrategyConfig validation and runtime partial updates."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from duav.strategy import Strategy, StrategyConfig, StrategyOperator


@pytest.mark.parametrize("bad", [
    {"nope": 1},
    {"d_stalk_m": 0.0},
    {"v_max_mps": 5.0},
    {"d_prey_m": 0.7},  # must be < d_stalk_m
    {"allowed_strategies": ["spot", "pounce"]},
    {"spot_position_m": (2.0, 0.0, 0.5)},  # outside the reachable space
    {"d_global_dir": (0.0, 0.0, 0.0)},
    {"grab_trigger_m": 0.02},  # > grab_tol_m
    {"prey_frame": "world"},
    {"after_catch": "watch"},
])
def test_invalid_configs_are_rejected(bad: dict) -> None:
    with pytest.raises(ValidationError):
        StrategyConfig(**bad)


def test_defaults_follow_the_brief_and_round_trip() -> None:
    c = StrategyConfig()
    assert (c.d_stalk_m, c.d_prey_m, c.grab_tol_m) == (0.6, 0.3, 0.01)
    assert c.h_T_c()[:3, 3].tolist() == [0.0, 0.06, 0.0]
    assert c.reach_spheres[0].center_m == (0.0, 0.0, 0.31)
    assert c.reach_spheres[0].radius_m == 0.78 and c.reach_floor_z_m == 0.1
    assert set(c.allowed_strategies) == set(Strategy)
    assert StrategyConfig.model_validate(c.model_dump()) == c
    assert StrategyConfig.model_validate_json(c.model_dump_json()) == c


@pytest.mark.parametrize(("partial", "fragment"), [
    ({"k_pp": 2.0}, "k_pp"),
    ({"k_p": -1.0}, "k_p"),
    ({"allowed_strategies": ["idle", "hunt"]}, "allowed_strategies"),
    ({"d_prey_m": 0.65}, "d_prey_m"),
])
def test_update_config_refuses_and_keeps_the_running_config(partial: dict, fragment: str) -> None:
    op = StrategyOperator()
    before = op.cfg
    ok, why = op.update_config(partial)
    assert not ok and fragment in why
    assert op.cfg is before
    assert op.counters.config_updates_refused == 1


def test_update_config_applies_gains_limits_distances_and_allowed() -> None:
    op = StrategyOperator()
    ok, why = op.update_config({"k_p": 3.5, "v_max_mps": 0.2, "d_stalk_m": 0.7,
                                "allowed_strategies": ["spot", "watch"]})
    assert ok, why
    assert op.cfg.k_p == 3.5 and op._lim_follow.v_max_mps == 0.2 and op.cfg.d_stalk_m == 0.7
    assert op.cfg.is_allowed(Strategy.IDLE) and not op.cfg.is_allowed(Strategy.STALK)
    assert op.update_config("k_p=3")[0] is False
