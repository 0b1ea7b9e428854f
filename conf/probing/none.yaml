# No exploration signal (aac_torch.probing.NoProbe).
defaults:
  - /schema/probing/none@_here_
  - _self_
