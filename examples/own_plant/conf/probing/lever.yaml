# A decaying sum of sines, different on each input: the option probing=lever of this folder, extending the packaged
# probing=sines.
defaults:
  - sines
  - _self_

amplitudes: [[0.3, 0.2], [0.3, 0.2]]
frequencies: [[1.3, 3.1], [1.9, 4.3]]
decay: 0.5
