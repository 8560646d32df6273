# @package loss
name: clip_ppo
clip_epsilon: 0.2
critic_coeff: 0.5
entropy_coeff: 0.0
normalize_advantage: true
