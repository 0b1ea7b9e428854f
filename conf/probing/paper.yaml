# The paper's probing signal, added to every input channel:
# amplitude e^(-decay t) (sin^2(pi t/5) cos(pi t/2) + sin^2(2 pi t/3) cos(0.1 t) + sin^2(-1.2 e^(-0.01 t)) cos(0.5 t)
#                         + sin^5(e^(-0.1 t)))
defaults:
  - /schema/probing/paper@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.probing.PaperProbe
amplitude: 0.01
decay: 1.0
