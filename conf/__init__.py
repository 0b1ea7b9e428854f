"""The packaged Hydra configs (the repository's conf/, mapped to aac_torch.conf at build time).

Importing it, as Hydra does when it loads these configs, registers what they name: the structured schemas of every
node (``/schema/...``) and the ``aac_unique_dir`` resolver of the run folders."""

from aac_torch import config_schema as _config_schema
from aac_torch import run_dir as _run_dir

_config_schema.register()
_run_dir.register()
