# @package _global_
# Thesis Table 3.1: the information mode and the communication each method needs, generated from
# conf/method/*.yaml (spacemarl/report/table3_1.py), beside the thesis's table. Trains nothing.
#   python -m spacemarl.run +experiment=table3_1
experiment: table3_1
entry: report.table3_1
