"""The packaged Hydra configs (the repository's conf/, mapped to aac_torch.conf at build time)."""
