# A tiny classic-control env for smoke tests and quick checks.
name: Pendulum-v1
num_envs: 4
max_episode_steps: 200
normalize_obs: false
batched_step: true           # Walker2d-v5 stepped for all sub-envs at once (recipes/walker2d_step.py:
                             # gymnasium's values, less Python); no effect on other envs
