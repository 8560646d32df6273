# @package loss
name: klpen_ppo
dtarg: 0.01
beta: 1.0
critic_coeff: 0.5
entropy_coeff: 0.0
normalize_advantage: true
