"""The shared checks (uavjax.validation) and EnvConfig's dict form: what is accepted, what is refused
and with which message, and that the dict form is plain JSON data that comes back as the same config."""
from __future__ import annotations

import json

import numpy as np
import pytest

from uavjax.config import TrainConfig
from uavjax.envs import EnvConfig
from uavjax.errors import ConfigError
from uavjax.validation import check_known_fields, checker, fail, is_finite_number, is_integer, is_number


def test_numbers_and_integers_refuse_bools():
    assert is_number(1) and is_number(0.5) and not is_number(True) and not is_number("1")
    assert not is_number(np.float32(1.0)) and is_number(np.float32(1.0), numpy=True)
    assert not is_number(np.bool_(True), numpy=True)
    assert is_finite_number(2.0) and not is_finite_number(float("nan")) and not is_finite_number(float("inf"))
    assert is_integer(3) and is_integer(3, 3) and not is_integer(3, 4) and not is_integer(False)
    assert not is_integer(3.0) and not is_integer(np.int64(3)) and is_integer(np.int64(3), 1, numpy=True)


def test_error_messages_name_owner_field_value_and_what_is_allowed():
    with pytest.raises(ConfigError, match=r"^Thing\.size = -1 is invalid: allowed an integer >= 0$"):
        fail("Thing", "size", -1, "an integer >= 0")
    check = checker("Thing")
    check(True, "size", -1, "anything")  # passes silently
    with pytest.raises(ConfigError, match=r"^Thing\.name = 'x' is invalid: allowed 'y'$"):
        check(False, "name", "x", "'y'")
    with pytest.raises(ConfigError, match=r"unknown EnvConfig field\(s\) \['dtt', 'zz'\]; known fields: "
                                          r"\['action_delay_steps', "):
        check_known_fields("EnvConfig", EnvConfig, ["dt", "zz", "dtt"])


def test_env_config_dict_is_json_data_and_round_trips():
    env = EnvConfig(dt=0.05, episode_steps=400, trajectory_params={"radius": 2.5},
                    wind_acceleration=(0.5, -0.5, 0.0), wind_gust_amplitude=(0.5,),
                    wind_gust_frequency=(0.2,), action_gain=(1.0,) * 6)
    d = env.to_dict()
    assert d["trajectory_params"] == {"radius": 2.5}
    assert d["wind_acceleration"] == [0.5, -0.5, 0.0] and d["action_gain"] == [1.0] * 6
    assert json.loads(json.dumps(d)) == d  # already plain JSON data
    assert EnvConfig.from_dict(d) == env
    assert EnvConfig.from_dict(json.loads(json.dumps(d))) == env
    # A dict written before a field existed: the field takes its default.
    old = {k: v for k, v in EnvConfig().to_dict().items() if k != "action_gain_range"}
    assert EnvConfig.from_dict(old) == EnvConfig()
    with pytest.raises(ConfigError, match=r"unknown EnvConfig field\(s\) \['dtt'\]"):
        EnvConfig.from_dict({"dtt": 0.1})
    with pytest.raises(ConfigError, match=r"EnvConfig\.dt = -1\.0 is invalid"):
        EnvConfig.from_dict({"dt": -1.0})
    # The training config stores its task in the same form.
    config = TrainConfig(algorithm="td3", env=env)
    assert config.to_dict()["env"] == d and TrainConfig.from_dict(config.to_dict()) == config
