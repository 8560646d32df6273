name: HalfCheetah-v5
num_envs: 8
max_episode_steps: 512       # T_e, the training horizon
normalize_obs: false
