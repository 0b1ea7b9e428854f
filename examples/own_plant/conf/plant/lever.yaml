# The example's own plant, imported from my_plant.py (on PYTHONPATH), with its true gains.
_target_: my_plant.LeverStage
a: 1.5
b: 0.8
