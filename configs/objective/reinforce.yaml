# @package loss
name: reinforce
