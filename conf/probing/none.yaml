_target_: aac_torch.probing.NoProbe
