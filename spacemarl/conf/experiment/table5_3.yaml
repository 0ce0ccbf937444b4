# @package _global_
entry: game.table5_3
