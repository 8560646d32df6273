name: Walker2d-v5
num_envs: ${per_worker:${collector.envs},${collector.workers}}   # envs per collector worker
max_episode_steps: 512       # T_e, the training horizon
normalize_obs: true          # running mean/std in the models, frozen at evaluation
