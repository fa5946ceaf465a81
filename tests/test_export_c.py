"""The C99 export (uavjax.export.c): the generated code, compiled with gcc, gives the actions of
``Policy.act`` within 1e-5 on observations of real episodes, its state carried over 200 steps, for an
LSTM actor (paper task, window 3, velocity feedback) and an MLP actor (quadrotor task, with
critic-only extras the C side never sees); its header records the digests and the layout; the object
needs nothing from libc or libm but ``expf`` and ``tanhf``."""
from __future__ import annotations

import json
import re
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from test_export import policy_actions
from uavjax import presets
from uavjax.agents.td3 import make_agent
from uavjax.envs.quadrotor_config import QuadrotorConfig
from uavjax.envs.tasks import task_of
from uavjax.envs.uav_env import EnvConfig
from uavjax.envs.wrappers import where_leading
from uavjax.export.c import HEADER, SOURCE, export_c, observation_names, operation_counts
from uavjax.export.common import config_sha256
from uavjax.policy import META_FILE, load_policy, save_policy

EPISODES, STEPS = 5, 200  # 1000 observations, the state carried across each episode's 200 steps
TOLERANCE = 1e-5
GCC = shutil.which("gcc")
pytestmark = pytest.mark.skipif(GCC is None, reason="gcc is not installed")

# Reads float32 observations [E][T][n] and writes float32 actions [E][T][m]; resets at each t = 0.
MAIN_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include "uavjax_policy.h"

int main(int argc, char **argv)
{
    float obs[UAVJAX_POLICY_OBS_SIZE], action[UAVJAX_POLICY_ACTION_SIZE];
    uavjax_policy_state state;
    long episodes, steps, e, t;
    FILE *in, *out;
    if (argc != 5) return 2;
    episodes = atol(argv[3]);
    steps = atol(argv[4]);
    in = fopen(argv[1], "rb");
    out = fopen(argv[2], "wb");
    if (!in || !out) return 3;
    for (e = 0; e < episodes; ++e) {
        for (t = 0; t < steps; ++t) {
            if (fread(obs, sizeof obs, 1, in) != 1) return 4;
            if (t == 0) uavjax_policy_reset(&state, obs);
            uavjax_policy_act(&state, obs, action);
            if (fwrite(action, sizeof action, 1, out) != 1) return 5;
        }
    }
    return fclose(out) == 0 ? 0 : 6;
}
"""

CASES = {
    # The paper's LSTM actor with a window of 3 (frame features read the previous frame's target)
    # and the velocity-feedback damper, from random starts.
    "paper_td3_lstm_bc": lambda: presets.load(
        "td3_lstm_bc", env=EnvConfig(episode_steps=STEPS, initial_state="random_offset"), window=3,
        lstm_size=8, actor_hidden=(16,), actor_init_scale=0.2, actor_init_damping=1.0),
    # The quadrotor's MLP actor on drawn references from random starts (an untrained actor crashes
    # after about 100 steps: the vehicle is then held); the critic's privileged extras lie beyond the
    # actor's part.
    "quadrotor_td3": lambda: presets.load(
        "td3", env=QuadrotorConfig(episode_steps=STEPS, initial_state="random",
                                   reference_distribution="train", max_position_error=10.0,
                                   privileged_observation=True),
        actor_hidden=(16, 16), actor_init_scale=0.3),
}


def _saved_policy(config, path):
    """A policy of ``config`` with freshly initialised actor parameters, saved and loaded back."""
    agent = make_agent(config)
    window = jnp.zeros((1, agent.window, agent.observation_size), jnp.float32)
    params = agent.actor.init(jax.random.PRNGKey(3), window)
    return load_policy(save_policy(path, config, params))


def _observations(policy) -> np.ndarray:
    """``[E, T, obs]`` observations of the policy's own episodes (a crashed vehicle is held)."""
    env = task_of(policy.env_config).make_env(policy.env_config)
    init, apply = policy.functional()

    def episode(key):
        state = env.reset(key)

        def body(c, _):
            state, carry = c
            action, carry = apply(carry, state.obs)
            state = where_leading(state.done > 0, state, env.step(state, action))
            return (state, carry), state.obs

        _, later = jax.lax.scan(body, (state, init(state.obs)), None, length=STEPS - 1)
        return jnp.concatenate([state.obs[None], later])

    keys = jax.random.split(jax.random.PRNGKey(11), EPISODES)
    return np.asarray(jax.jit(jax.vmap(episode))(keys))


def _c_actions(directory, obs: np.ndarray, action_size: int) -> np.ndarray:
    """The generated C, built with the test main, run on ``obs``."""
    (directory / "main.c").write_text(MAIN_C)
    binary = directory / "policy_test"
    subprocess.run([GCC, "-std=c99", "-O2", "-Wall", "-Werror", "-o", str(binary), str(directory / "main.c"),
                    str(directory / SOURCE), "-lm"], check=True, capture_output=True, text=True)
    obs_path, out_path = directory / "obs.bin", directory / "actions.bin"
    np.ascontiguousarray(obs, np.float32).tofile(obs_path)
    subprocess.run([str(binary), str(obs_path), str(out_path), str(obs.shape[0]), str(obs.shape[1])],
                   check=True, timeout=60)
    return np.fromfile(out_path, np.float32).reshape(obs.shape[:2] + (action_size,))


@pytest.fixture(scope="module", params=sorted(CASES))
def exported(request, tmp_path_factory):
    directory = tmp_path_factory.mktemp(request.param)
    policy = _saved_policy(CASES[request.param](), directory / "policy")
    files = export_c(policy, directory / "c")
    return policy, files, directory / "c"


def test_c_actions_equal_policy_act(exported):
    policy, _, directory = exported
    obs = _observations(policy)
    want = policy_actions(policy, obs)
    assert np.all(np.isfinite(obs)) and np.std(want) > 0.05  # actions that say something
    n = policy.actor_observation_size
    got = _c_actions(directory, obs[..., :n], policy.agent.action_size)  # the actor's part only
    error = float(np.max(np.abs(got - want)))
    assert error <= TOLERANCE, f"max |C - Policy.act| = {error:.3g}"


def test_header_records_the_policy(exported):
    policy, (header, source), _ = exported
    assert (header.name, source.name) == (HEADER, SOURCE)
    text = header.read_text()
    meta = json.loads((policy.path / META_FILE).read_text())

    def macro(name):
        return re.search(rf"#define UAVJAX_POLICY_{name} (\S+)", text).group(1)

    assert macro("CONFIG_SHA256") == f'"{config_sha256(policy)}"'
    assert macro("PARAMS_SHA256") == f'"{meta["params_sha256"]}"'
    assert int(macro("OBS_SIZE")) == policy.actor_observation_size
    assert int(macro("WINDOW")) == policy.window
    assert int(macro("ACTION_SIZE")) == policy.agent.action_size
    for i, name in enumerate(observation_names(policy)):
        assert f"[{i:2d}] {name}\n" in text
        assert f'"{name}"' in source.read_text()


def test_object_needs_only_expf_and_tanhf(exported):
    _, (_, source), directory = exported
    obj = directory / "policy.o"
    subprocess.run([GCC, "-std=c99", "-Os", "-Wall", "-Wextra", "-pedantic", "-Werror", "-c", str(source),
                    "-o", str(obj)], check=True, capture_output=True, text=True)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm is not installed")
    listing = subprocess.run([nm, "-u", str(obj)], check=True, capture_output=True, text=True).stdout
    undefined = listing.split()
    assert set(undefined) - {"U"} <= {"expf", "tanhf"}, undefined


# By hand: LSTM 8 over 3 frames of 18 features (no recurrent term at the first frame), head 26-16-6,
# the 3x3 damper; MLP 34-16-16-4.
OPERATIONS = {"paper_td3_lstm_bc": {"macs": 3 * 18 * 32 + 2 * 8 * 32 + 26 * 16 + 16 * 6 + 9,
                                    "expf": 3 * 8 * 3, "tanhf": 2 * 8 * 3 + 6},
              "quadrotor_td3": {"macs": 34 * 16 + 16 * 16 + 16 * 4, "expf": 0, "tanhf": 4}}


@pytest.mark.parametrize("case", sorted(CASES))
def test_operation_counts(case):
    from uavjax.policy import Policy

    config = CASES[case]()
    agent = make_agent(config)
    params = agent.actor.init(jax.random.PRNGKey(0), jnp.zeros((1, agent.window, agent.observation_size)))
    ops = operation_counts(Policy(config, params))
    assert {k: ops[k] for k in OPERATIONS[case]} == OPERATIONS[case]
    assert ops["flops"] == 2 * ops["macs"]
