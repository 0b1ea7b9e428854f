# The paper's probing signal, added to every input channel (aac_torch.probing.PaperProbe):
# amplitude e^(-decay t) (sin^2(pi t/5) cos(pi t/2) + sin^2(2 pi t/3) cos(0.1 t) + sin^2(-1.2 e^(-0.01 t)) cos(0.5 t)
#                         + sin^5(e^(-0.1 t)))
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/probing/paper@_here_
  - _self_
