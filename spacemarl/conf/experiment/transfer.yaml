# @package _global_
# Thesis 3.4: train on the ground double integrator (budget.transfer_frames: 200,000 at
# budget=thesis), then initialise the Clohessy-Wiltshire run from those actor and critic weights.
experiment: transfer
pretrain_dynamics: ground
