# A tiny classic-control env for smoke tests and quick checks.
name: Pendulum-v1
num_envs: ${per_worker:${collector.envs},${collector.workers}}   # envs per collector worker
max_episode_steps: 200
normalize_obs: false
