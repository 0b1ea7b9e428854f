defaults:
  - /schema/probing/none@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.probing.NoProbe
