name: HalfCheetah-v5
num_envs: 16                 # per collector worker
max_episode_steps: 512       # T_e, the training horizon
normalize_obs: true          # running mean/std in the models, frozen at evaluation
batched_step: true           # Walker2d-v5 stepped for all sub-envs at once (recipes/walker2d_step.py:
                             # gymnasium's values, less Python); no effect on other envs
