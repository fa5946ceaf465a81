"""The learner study's rows and columns (no training: the configs and the summary of given logs)."""
import numpy as np
import pytest

from experiments.studies import learner
from uavjax import presets
from uavjax.errors import UsageError


def test_each_element_row_differs_from_the_preset_in_that_element_only():
    args = learner.Args()
    recipe = learner.row_config(args, "preset").to_dict()
    assert learner.row_config(args, "preset") == presets.load("td3")
    paper = learner.row_config(args, "published").to_dict()
    assert all(paper[k] == v for k, v in presets.overlay_fields("published", "td3").items())
    for row, overrides in learner.ELEMENTS.items():
        d = learner.row_config(args, row).to_dict()
        changed = {k for k in d if d[k] != recipe[k]}
        assert changed == set(overrides), row
        for k, v in overrides.items():
            assert d[k] == (recipe["exploration_noise"] if v == "exploration_noise" else v)
            assert d[k] == paper[k] or (k == "exploration_noise_min" and v == "exploration_noise")
    for row, overrides in learner.EARLIER_VALUES.items():
        d = learner.row_config(args, row).to_dict()
        assert {k for k in d if d[k] != recipe[k]} == set(overrides), row
        assert all(d[k] == v != recipe[k] != paper[k] for k, v in overrides.items()), row


def test_published_row_is_the_published_learner_and_env_rows_keep_the_lockstep_steps():
    args = learner.Args(episodes=1024)
    paper = learner.row_config(args, "published")
    assert paper.tau == 0.005 and paper.target_update == "with_actor"
    assert paper.episodes == 1024
    base = learner.row_config(args, "preset")
    for row, fields in learner.ENV_ROWS.items():
        c = learner.row_config(args, row)
        assert (c.num_envs, c.batch_size) == (fields["num_envs"], fields["batch_size"])
        assert c.total_steps == base.total_steps and c.episodes == c.num_envs * base.rounds
    with pytest.raises(UsageError, match="unknown row 'fast'"):
        learner.row_config(args, "fast")


def test_summary_columns_by_hand():
    # 2 seeds x 4 chunks; the worst seed per chunk is 2.5, 0.07, 0.055, 0.048.
    logs = {"eval": {"position_mae": [[2.5, 0.07, 0.05, 0.048], [0.3, 0.065, 0.055, 0.041]]}}
    config = learner.row_config(learner.Args(), "preset")
    r = learner.summarise(logs, config, compile_seconds=10.0, run_seconds=40.0)
    assert r["final"] == [0.048, 0.041] and r["worst_final"] == 0.048 and r["worst_eval"] == 2.5
    # 10 s per chunk: 0.06 first held by the worst seed after chunk 3, 0.05 after chunk 4
    assert r["seconds_to"] == {"0.06": 40.0, "0.05": 50.0}
    never = learner.summarise({"eval": {"position_mae": [[0.9, 0.8]]}}, config, 1.0, 2.0)
    assert never["seconds_to"] == {"0.06": None, "0.05": None}
    md = learner.markdown({"rows": {"preset": r}})
    assert "| preset | 32 × 256 × 1 |" in md and "| 0.0480 | 40 s | 50 s | 2.500 |" in md


def test_zero_action_figure_is_the_vehicle_left_at_rest():
    """Zero action from rest: the vehicle never moves, so the overall position MAE is the mean of
    |p_ref| over steps and axes, computed here from the recorded reference."""
    import jax
    import jax.numpy as jnp

    from uavjax import evaluation
    from uavjax.envs.uav_env import EnvConfig, UAVTrackingEnv

    env = UAVTrackingEnv(EnvConfig())
    episode = evaluation.rollout(env, lambda obs: None, lambda c, obs: (jnp.zeros(6), c),
                                 jax.random.PRNGKey(0))
    assert np.allclose(np.asarray(episode.position), 0.0)
    by_hand = np.abs(np.asarray(episode.target_position)).mean()
    assert np.isclose(learner.ZERO_ACTION_MAE, by_hand, atol=1e-4)


def test_a_tiny_study_runs_and_renders(tmp_path):
    """Two rows at a tiny size through the runner: the JSON holds each row's columns and config,
    the Markdown and the sweep section render from it, and a rerun resumes (nothing retrained)."""
    import json

    from experiments.studies import learner as study

    args = learner.Args(seeds=1, episodes=64, episode_steps=10, warmup_steps=8, actor_freeze_steps=4,
                        actor_lr_ramp_steps=4, batch_size=16, actor_hidden=(8,), critic_hidden=(8,),
                        rows=("preset", "published"))
    data = study.run(args, tmp_path, log=lambda s: None)
    saved = json.loads((tmp_path / "learner.json").read_text())
    assert saved["rows"].keys() == {"preset", "published"} and saved["args"]["episodes"] == 64
    for row in ("preset", "published"):
        r = saved["rows"][row]
        assert len(r["final"]) == 1 and r["worst_eval"] >= r["worst_final"] > 0
        assert r["config"]["tau"] == (0.1 if row == "preset" else 0.005)
    assert saved["rows"]["published"]["config"]["chunk_rounds"] == 16  # the published learner's own
    assert "| preset | 32 × 16 × 1 | 64 |" in (tmp_path / "learner.md").read_text()
    assert study.section(saved).startswith("## Extra study: the from-scratch learner")
    again = study.run(args, tmp_path, log=lambda s: None)
    assert again["rows"]["preset"]["final"] == data["rows"]["preset"]["final"]
