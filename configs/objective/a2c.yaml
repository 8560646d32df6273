# @package loss
name: a2c
critic_coeff: 0.5
entropy_coeff: 0.0
