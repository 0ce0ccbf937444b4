# @package _global_
entry: game.fig5_1
