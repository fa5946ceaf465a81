"""Train Stable-Baselines3 TD3 (PyTorch) on the uavjax tracking task through the Gymnasium adapter.

Stable-Baselines3 is *not* a dependency of uavjax; install it (and PyTorch) yourself, e.g. (tested
with torch 2.13.0+cpu and stable-baselines3 2.9.2)::

    pip install torch --index-url https://download.pytorch.org/whl/cpu && pip install stable-baselines3

Then::

    python examples/sb3_td3.py --timesteps 200000            # paper task: spiral, dt 0.1, 200 steps
    python examples/sb3_td3.py --timesteps 20000 --dt 0.05 --episode-steps 400

The script trains ``TD3("MlpPolicy")`` with Gaussian exploration noise, then runs one deterministic
episode of the training task's evaluation task (``EnvConfig.evaluation_config()``: from rest, no
disturbance, fixed reference) and prints the docs/task.md §4 position/velocity MAE and RMSE beside those of
the observation-only PD controller (``uavjax.control``) and the optimal-control limit
(``uavjax.limit``) of the same task.
SB3 rescales its tanh actor to the ±5 action box of the env by itself. Expect TD3 from scratch to need
~10⁵–10⁶ steps on this task (docs/learning.md); the PD row shows what a good tracker reaches.
The trained model is saved to ``--save`` (default ``td3_uavjax.zip`` in the working directory).
"""
from __future__ import annotations

import argparse

import numpy as np

try:
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise
except ImportError as error:  # pragma: no cover - depends on the user's environment
    raise SystemExit("this example needs Stable-Baselines3: pip install stable-baselines3") from error

from uavjax.control import evaluate_policy, pd_controller
from uavjax.gym import UAVTrackingGymEnv
from uavjax.limit import metrics_of, optimal_control_limit


def run_episode(env: UAVTrackingGymEnv, model, seed: int) -> dict:
    """One deterministic episode; docs/task.md §4 metrics from the post-step pairs in ``info``."""
    obs, _ = env.reset(seed=seed)
    positions, velocities, targets, target_velocities = [], [], [], []
    truncated = False
    while not truncated:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, _, truncated, info = env.step(action)
        positions.append(info["position"])
        velocities.append(info["velocity"])
        targets.append(info["target_position"])
        target_velocities.append(info["target_velocity"])
    return metrics_of(*(np.asarray(a, np.float64) for a in
                        (positions, velocities, targets, target_velocities)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--dt", type=float, default=0.1)
    parser.add_argument("--episode-steps", type=int, default=200)
    parser.add_argument("--action-noise-std", type=float, default=0.0,
                        help="docs/task.md §5.3 disturbance σ of the env (not the exploration noise)")
    parser.add_argument("--exploration-sigma", type=float, default=0.5, help="m/s², rad/s²")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--save", default="td3_uavjax", help="path of the saved model (SB3 adds .zip)")
    args = parser.parse_args()

    env = UAVTrackingGymEnv(dt=args.dt, episode_steps=args.episode_steps,
                            action_noise_std=args.action_noise_std)
    n_actions = env.action_space.shape[-1]
    model = TD3(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=1_000_000,
        learning_starts=1_000,
        batch_size=256,
        gamma=0.99,
        action_noise=NormalActionNoise(np.zeros(n_actions), args.exploration_sigma * np.ones(n_actions)),
        policy_kwargs={"net_arch": [400, 300]},
        seed=args.seed,
        verbose=1,
    )
    model.learn(total_timesteps=args.timesteps, log_interval=10)

    eval_config = env.config.evaluation_config()
    rows = {
        "SB3 TD3": run_episode(UAVTrackingGymEnv(eval_config), model, seed=args.seed),
        "PD (observation-only)": evaluate_policy(eval_config, *pd_controller(eval_config)),
        "optimal-control limit (L1)": optimal_control_limit(eval_config, "l1").metrics,
    }
    print(f"\n{'':28s} {'pos MAE x':>10s} {'y':>8s} {'z':>8s} {'overall':>8s} {'pos RMSE':>9s}")
    for name, m in rows.items():
        mae, rmse = m["position"]["mae"], m["position"]["rmse"]["overall"]
        print(f"{name:28s} {mae['x']:10.4f} {mae['y']:8.4f} {mae['z']:8.4f} {mae['overall']:8.4f} "
              f"{rmse:9.4f}")
    model.save(args.save)


if __name__ == "__main__":
    main()
